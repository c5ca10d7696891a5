"""``benchmarks/host_steal``: /proc/stat parsing on hand-written text, the meter's arithmetic, the spinners."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from benchmarks import host_steal

TICK = 1.0 / os.sysconf("SC_CLK_TCK")


def _stat(cpu0: list[int], cpu1: list[int]) -> str:
    total = [a + b for a, b in zip(cpu0, cpu1, strict=True)]
    rows = [("cpu ", total), ("cpu0", cpu0), ("cpu1", cpu1)]
    return "\n".join(f"{n} {' '.join(map(str, v))} 0 0" for n, v in rows) + "\nintr 123 4 5\nctxt 99\n"


def test_cpu_seconds_sums_busy_columns_and_keeps_idle_and_steal_apart(tmp_path: Path) -> None:
    #                user nice sys idle iowait irq softirq steal
    p = tmp_path / "stat"
    p.write_text(_stat([100, 5, 20, 800, 10, 1, 4, 7], [3, 0, 2, 990, 0, 0, 0, 0]))
    s = host_steal.cpu_seconds(str(p))
    assert sorted(s) == [0, 1]  # the "cpu" total row and the other lines are not CPUs
    assert s[0].busy == pytest.approx(130 * TICK)
    assert s[0].idle == pytest.approx(810 * TICK)
    assert s[0].steal == pytest.approx(7 * TICK)
    assert s[1].steal == 0.0


def test_cpu_seconds_of_an_unreadable_file_is_empty(tmp_path: Path) -> None:
    assert host_steal.cpu_seconds(str(tmp_path / "missing")) == {}
    assert host_steal.StealMeter().summary().startswith("not available")


def test_the_meter_reports_the_difference_over_its_window(monkeypatch: pytest.MonkeyPatch) -> None:
    C = host_steal.CpuSeconds
    samples = iter(
        [
            {0: C(busy=10.0, idle=5.0, steal=1.0), 1: C(busy=1.0, idle=20.0, steal=0.0)},
            {0: C(busy=10.9, idle=5.05, steal=1.05), 1: C(busy=1.1, idle=20.9, steal=0.0)},
        ]
    )
    monkeypatch.setattr(host_steal, "cpu_seconds", lambda: next(samples))
    with host_steal.StealMeter() as m:
        pass
    assert m.steal_ms == pytest.approx({0: 50.0, 1: 0.0})
    assert m.busy_pct[0] == pytest.approx(90.0)  # 0.9 of 1.0 s accounted (busy + idle + steal)
    assert m.busy_pct[1] == pytest.approx(10.0)
    assert m.summary() == "cpu0 50 ms (90 % busy), cpu1 0 ms (10 % busy)"


def test_spinners_run_pinned_for_the_block_and_are_gone_after() -> None:
    cpu = max(os.sched_getaffinity(0))
    with host_steal.spinners([cpu]) as spinning:
        assert len(spinning) == 1
        assert os.sched_getaffinity(spinning[0]) == {cpu}
    assert not Path(f"/proc/{spinning[0]}").exists()
