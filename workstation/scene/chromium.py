"""How this project launches Debian's headless Chromium (browser tests and the jitter benchmark).

Never a downloaded browser: Playwright is pointed at ``/usr/bin/chromium`` (``apt-get install
chromium``). The flags keep it off the (closed) network and make it render WebGL in software
through SwiftShader, as there is no GPU here.
"""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)
