"""Browser fixtures: the workstation in-process on a free port, and Debian's Chromium via Playwright.

Never downloads a browser: Playwright launches ``/usr/bin/chromium`` (``apt-get install
chromium``; ``.ci/run`` does it; ``tests/support/chromium.py``). Skipped, with the reason, only
when that binary is missing.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from typing import Any

import pytest

from tests.support import chromium
from tests.support.net import free_port


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not chromium.CHROMIUM.exists():
        skip = pytest.mark.skip(reason=f"{chromium.CHROMIUM} is missing (apt-get install -y chromium)")
        for item in items:
            if "tests/browser" in str(item.fspath):
                item.add_marker(skip)


def browser_workstation() -> Iterator[Any]:
    """A simulated workstation at 125 Hz on a free loopback port, closed after the ``yield``."""
    from workstation.app.serve import start_workstation

    ws = start_workstation(host="127.0.0.1", port=free_port(), rate_hz=125.0)
    yield ws
    ws.close()


@pytest.fixture(scope="package")
def workstation() -> Iterator[Any]:
    yield from browser_workstation()


@pytest.fixture(scope="package")
def browser_context() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p, tempfile.TemporaryDirectory(prefix="sdm-chromium-") as profile:
        # 900 x 560 px: SwiftShader renders every frame on the CPU the tests share
        ctx = chromium.launch(p, profile, width=900, height=560)
        yield ctx
        ctx.close()
