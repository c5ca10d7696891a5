"""Why the control loop missed a period: the kernel's own tracer (ftrace) on the loop's CPU.

Linux only, as root (tracefs). ``KernelTrace`` records, on the given CPUs, the scheduler's
switches and wake-ups, timer interrupts and expiries, and interrupt / softirq entries, with the
``mono`` clock (``time.monotonic``). ``attribute`` then takes each missed period of the loop
(its start-to-start interval ``T_k > 1.5 T``, from the loop's own snapshots) and sorts it by
what the trace shows between the end of the previous period and the end of the late one:

- **CPU silent**: the CPU recorded nothing at all (no timer tick, no interrupt) for longer
  than ``silent_s``: the timer interrupt that was due then was not delivered. Inside a VM that
  is the host not running the vCPU (or a guest section with interrupts off); no program in
  the guest can change it.
- **another task kept the CPU**: the loop's wake-up came on time but it ran only more than a
  millisecond later: another task was inside the (non-preemptible) kernel, named in ``held_by``.
- **other**: neither (e.g. the loop's own work ran long, or the trace lacks the events).

The loop thread is found by its priority (``SCHED_FIFO 40``: kernel prio 59).
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

TRACEFS = Path("/sys/kernel/tracing")
EVENTS = (
    "sched/sched_switch",
    "sched/sched_wakeup",
    "timer/hrtimer_expire_entry",
    "irq_vectors/local_timer_entry",
    "irq_vectors/reschedule_entry",
    "irq_vectors/call_function_single_entry",
    "irq/irq_handler_entry",
    "irq/softirq_entry",
)
_LINE = re.compile(r"\s*(.+?)\s+\[(\d+)\]\s+\S+\s+([\d.]+):\s+(\S+):\s*(.*)")


def available() -> str | None:
    """None if tracing can be used here, else why not."""
    if os.geteuid() != 0:
        return "kernel tracing needs root"
    if not TRACEFS.exists():
        return f"{TRACEFS} does not exist"
    if not (TRACEFS / "trace").exists():
        with contextlib.suppress(OSError):
            os.system(f"mount -t tracefs nodev {TRACEFS} 2>/dev/null")
    if not (TRACEFS / "trace").exists():
        return f"tracefs is not mounted at {TRACEFS}"
    missing = [e for e in EVENTS if not (TRACEFS / "events" / e / "enable").exists()]
    return f"events missing: {missing}" if missing else None


def _write(name: str, value: str) -> None:
    (TRACEFS / name).write_text(value)


@contextlib.contextmanager
def kernel_trace(cpus: Sequence[int], out: Path, buffer_kb: int = 400_000) -> Iterator[None]:
    """Trace ``cpus`` while the block runs; the text trace is written to ``out`` afterwards."""
    old = {n: (TRACEFS / n).read_text().strip() for n in ("tracing_cpumask", "buffer_size_kb")}
    mask = sum(1 << c for c in cpus)
    _write("tracing_on", "0")
    _write("trace", "")
    _write("tracing_cpumask", f"{mask:x}")
    _write("buffer_size_kb", str(buffer_kb))
    _write("trace_clock", "mono")
    for e in EVENTS:
        _write(f"events/{e}/enable", "1")
    _write("tracing_on", "1")
    try:
        yield
    finally:
        _write("tracing_on", "0")
        with open(TRACEFS / "trace") as src, open(out, "w") as dst:
            for line in src:
                dst.write(line)
        for e in EVENTS:
            _write(f"events/{e}/enable", "0")
        _write("trace", "")
        _write("tracing_cpumask", old["tracing_cpumask"].split()[0])
        _write("buffer_size_kb", old["buffer_size_kb"].split()[0])


@dataclass
class Attribution:
    """Missed periods sorted by cause (see the module doc)."""

    missed: int = 0
    silent: int = 0
    held: int = 0
    other: int = 0
    held_by: collections.Counter[str] = field(default_factory=collections.Counter)
    longest_silence_s: float = 0.0


def attribute(
    trace: Path,
    end_mono_s: Sequence[float],
    periods_s: Sequence[float],
    period_s: float,
    silent_s: float = 2.5e-3,
    loop_prio: int = 59,
) -> Attribution:
    """Sort the loop's missed periods by what the trace shows (``end_mono_s[k]``: when period k
    published its snapshot, ``time.monotonic`` [s]; ``periods_s[k]``: its start-to-start
    interval [s])."""
    late = [k for k in range(1, len(periods_s)) if periods_s[k] > 1.5 * period_s]
    res = Attribution(missed=len(late))
    if not late:
        return res
    lo, hi = end_mono_s[late[0] - 1] - 0.01, end_mono_s[late[-1]] + 0.01
    ev: list[tuple[float, str, str, str]] = []
    with open(trace) as f:
        for line in f:
            m = _LINE.match(line)
            if m is None:
                continue
            t = float(m.group(3))
            if lo <= t <= hi:
                ev.append((t, m.group(1), m.group(4), m.group(5)))
    ts = [e[0] for e in ev]
    wake_tag, run_tag = f"prio={loop_prio} ", f"next_prio={loop_prio}"
    for k in late:
        t0, t1 = end_mono_s[k - 1], end_mono_s[k]
        seg = ev[bisect.bisect_left(ts, t0) : bisect.bisect_left(ts, t1)]
        marks = [t0] + [e[0] for e in seg] + [t1]
        silence = max(b - a for a, b in zip(marks, marks[1:], strict=False))
        res.longest_silence_s = max(res.longest_silence_s, silence)
        if silence > silent_s:
            res.silent += 1
            continue
        wakes = [e for e in seg if e[2] == "sched_wakeup" and wake_tag in e[3] + " "]
        if wakes:
            tw = wakes[-1][0]
            runs = [e for e in seg if e[0] >= tw and e[2] == "sched_switch" and e[3].endswith(run_tag)]
            if runs and runs[0][0] - tw > 1e-3:
                res.held += 1
                prev = re.search(r"prev_comm=(.+?) prev_pid=", runs[0][3])
                res.held_by[prev.group(1) if prev else "?"] += 1
                continue
        res.other += 1
    return res
