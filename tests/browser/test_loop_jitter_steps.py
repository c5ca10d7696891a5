"""``benchmarks/loop_jitter.py``'s GUI steps: a click that does not complete (a stalled page) is a
STALLED row of its report with the time it took, not a Playwright traceback."""

from __future__ import annotations

from typing import Any

import pytest


def test_a_click_that_does_not_complete_is_a_stalled_row(
    browser_context: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    from benchmarks.loop_jitter import _Steps, report_steps

    page = browser_context.new_page()
    try:
        page.set_content("<button disabled>Take control</button>")  # never clickable: Playwright waits
        button = page.get_by_role("button", name="Take control")
        steps = _Steps()
        assert steps.run("load", lambda: button.wait_for(timeout=5000))
        got = steps.run("click Take control", lambda: button.click(timeout=300))
    finally:
        page.close()
    assert got is None
    (n0, _, r0), (n1, dt, r1) = steps.rows
    assert (n0, r0) == ("load", "ok")
    assert n1 == "click Take control" and r1.startswith("STALLED: ") and "300ms" in r1 and 0.3 <= dt < 10
    report_steps(steps.rows)
    out = capsys.readouterr().out
    assert "click Take control" in out and "STALLED" in out and "without a drag" in out and "Traceback" not in out
