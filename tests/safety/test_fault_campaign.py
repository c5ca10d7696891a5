"""The fault campaign's own machinery (benchmarks/fault_campaign.py), once per fault on a fast
subset, against the real peers and the real control process: the same pass conditions as the
campaign (stopped within the bound, 0 commands after the stop, 0 unreadable recordings), so the
campaign code cannot rot unnoticed."""

from __future__ import annotations

import pytest

from benchmarks import fault_campaign as fc

FAST = ["workstation SIGTERM", "encoder -1 count", "foreign Origin"]


@pytest.mark.parametrize("name", FAST)
def test_the_campaign_passes_once(name: str) -> None:
    lines: list[str] = []
    (row,) = fc.run([name], 1, out=lambda *a, **_: lines.append(" ".join(map(str, a))))
    report = "\n".join(lines)
    assert not row.errors, report
    (shot,) = row.shots
    assert shot.ok, report
    assert shot.commands_after == 0 and shot.unreadable == 0, report
    bound = row.fault.bound_s
    if bound is None:
        assert shot.stop_s is None, report
    else:
        assert shot.stop_s is not None and shot.stop_s <= bound, report
    assert row.passed and row.cells()[-1] == "PASS", report


def test_the_table_has_every_column_and_fails_a_command_after_the_stop() -> None:
    fault = fc.faults()[0]
    good = fc.Row(fault, [fc.Shot(0.001, 0, 0)])
    bad = fc.Row(fault, [fc.Shot(0.001, 1, 0)])
    late = fc.Row(fault, [fc.Shot(1.0, 0, 0)])
    unreadable = fc.Row(fault, [fc.Shot(0.001, 0, 1)])
    assert good.passed and not bad.passed and not late.passed and not unreadable.passed
    head, rule, *rows = fc.table([good, bad]).splitlines()
    assert head.count("|") == len(fc.HEAD) + 1 and "commands after" in head and "unreadable" in head
    assert rows[0].endswith("| PASS |") and rows[1].endswith("| FAIL |")
