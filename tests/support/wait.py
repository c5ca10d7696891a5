"""``wait_until``: the one polling helper of the tests and benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def wait_until(
    pred: Callable[[], T],
    timeout_s: float,
    what: str,
    *,
    state: Callable[[], object] | None = None,
    poll_s: float = 0.005,
    page: Any = None,
) -> T:
    """Poll ``pred`` until it returns a truthy value, and return that value.

    After ``timeout_s`` raise ``AssertionError`` naming ``what`` (and ``state()``: what was seen
    last). With a Playwright ``page``, wait through it so its event callbacks run meanwhile.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            seen = f"; last seen: {state()}" if state is not None else ""
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}{seen}")
        if page is not None:
            page.wait_for_timeout(max(1.0, poll_s * 1000.0))
        else:
            time.sleep(poll_s)
