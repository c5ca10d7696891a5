"""Polling helpers of the tests and benchmarks: ``wait_until`` and ``stays_false``."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def wait_until(
    pred: Callable[[], T],
    timeout_s: float,
    what: str,
    page: Any = None,
    *,
    state: Callable[[], object] | None = None,
    poll_s: float = 0.005,
) -> T:
    """Poll ``pred`` until it returns a truthy value, and return that value.

    After ``timeout_s`` raise ``AssertionError`` naming ``what`` (and ``state()``: what was seen
    last). With a Playwright ``page``, wait through it (at least 20 ms a poll) so its event
    callbacks run meanwhile.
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
            page.wait_for_timeout(max(20.0, poll_s * 1e3))
        else:
            time.sleep(poll_s)


def stays_false(pred: Callable[[], object], duration_s: float, poll_s: float = 0.005) -> bool:
    """True if ``pred`` stayed falsy for ``duration_s`` (polled every ``poll_s``)."""
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        if pred():
            return False
        time.sleep(poll_s)
    return not pred()
