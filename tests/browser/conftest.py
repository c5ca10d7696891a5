"""Browser fixtures: the workstation in-process on a free port, and Debian's Chromium via Playwright.

Never downloads a browser: Playwright launches ``/usr/bin/chromium`` (``apt-get install
chromium``; ``.ci/run`` does it). Skipped, with the reason, only when that binary is missing.
Headless Chromium renders WebGL through SwiftShader here.
"""

from __future__ import annotations

import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from workstation.scene.chromium import CHROMIUM, CHROMIUM_ARGS

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not CHROMIUM.exists():
        skip = pytest.mark.skip(reason=f"{CHROMIUM} is missing (apt-get install -y chromium)")
        for item in items:
            if "tests/browser" in str(item.fspath):
                item.add_marker(skip)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="package")
def workstation() -> Iterator[Any]:
    from workstation.app.serve import start_workstation

    ws = start_workstation(host="127.0.0.1", port=free_port(), rate_hz=125.0)
    yield ws
    ws.close()


@pytest.fixture(scope="package")
def browser_context() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory(prefix="sdm-chromium-") as profile:
        ctx = p.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1100, "height": 700},
        )
        yield ctx
        ctx.close()
