"""How this project launches Debian's headless Chromium (browser tests and the jitter benchmark).

Never a downloaded browser: Playwright is pointed at ``/usr/bin/chromium`` (``apt-get install
chromium``). The flags keep it off the (closed) network and make it render WebGL in software
through SwiftShader, as there is no GPU here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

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


def launch(playwright: Any, profile_dir: str, width: int = 1100, height: int = 700) -> Any:
    """A Chromium browser context with its own profile in ``profile_dir`` (Playwright's
    ``launch_persistent_context``), viewport ``width`` × ``height`` px."""
    return playwright.chromium.launch_persistent_context(
        profile_dir,
        executable_path=str(CHROMIUM),
        args=CHROMIUM_ARGS,
        headless=True,
        viewport={"width": width, "height": height},
    )
