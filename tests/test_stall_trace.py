"""``benchmarks/stall_trace.attribute`` on a hand-written ftrace text with known causes."""

from __future__ import annotations

from pathlib import Path

from benchmarks import stall_trace

T = 0.002


def _sw(t: float, prev: str, nxt: str, nprio: int, task: str = "x-1") -> str:
    return (
        f"  {task} [001] d..2. {t:.6f}: sched_switch: prev_comm={prev} prev_pid=7 prev_prio=120 "
        f"prev_state=R ==> next_comm={nxt} next_pid=9 next_prio={nprio}"
    )


def _wake(t: float, task: str = "x-1") -> str:
    return f"  {task} [001] d.h.. {t:.6f}: sched_wakeup: comm=python pid=9 prio=59 target_cpu=001"


def _tick(t: float, task: str = "x-1") -> str:
    return f"  {task} [001] d.h.. {t:.6f}: local_timer_entry: vector=236"


def test_missed_periods_sorted_by_cause(tmp_path: Path) -> None:
    lines = ["# tracer: nop"]
    # period 1 -> 2 ends at 10.006 (6 ms): the CPU records nothing from 10.0005 to 10.0055
    lines += [_tick(10.0005), _wake(10.0055), _sw(10.00551, "Chrome", "python", 59)]
    # period 3 ends at 10.014 (4 ms): woken at 10.0115 on time, a worker ran until 10.0133
    for t in (10.0105, 10.0115, 10.0125, 10.0133):
        lines.append(_tick(t, "DedicatedWorker-5"))
    lines.insert(-3, _wake(10.0115, "DedicatedWorker-5"))
    lines += [_sw(10.0133, "DedicatedWorker", "python", 59, "DedicatedWorker-5")]
    # period 5 ends at 10.022 (4 ms): busy trace, woken and run at once: neither
    for t in (10.0185, 10.0195, 10.0205, 10.0215):
        lines.append(_tick(t))
    lines += [_wake(10.0210), _sw(10.02101, "a", "python", 59)]
    trace = tmp_path / "trace.txt"
    trace.write_text("\n".join(sorted(lines[1:], key=lambda s: float(s.split(":")[0].split()[-1]))) + "\n")
    ends = [10.000, 10.006, 10.010, 10.014, 10.018, 10.022, 10.024]
    periods = [T, 0.006, T, 0.004, T, 0.004, T]
    a = stall_trace.attribute(trace, ends, periods, T)
    assert (a.missed, a.silent, a.held, a.other) == (3, 1, 1, 1)
    assert a.held_by == {"DedicatedWorker": 1}
    assert abs(a.longest_silence_s - 0.005) < 1e-6


def test_no_missed_periods(tmp_path: Path) -> None:
    trace = tmp_path / "t.txt"
    trace.write_text("# empty\n")
    a = stall_trace.attribute(trace, [1.0, 1.002, 1.004], [T, T, T], T)
    assert (a.missed, a.silent, a.held, a.other) == (0, 0, 0, 0)
