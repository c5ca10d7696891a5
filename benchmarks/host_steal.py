"""What the host takes from a virtual machine's CPUs: steal time, and a load that makes it take some.

Under KVM with steal-time accounting (``kvm-clock`` and the ``steal`` column of ``/proc/stat``),
the guest kernel counts, per vCPU, the time its vCPU thread was runnable on the host but not
running. A period missed while the loop's CPU recorded no event at all (``stall_trace``'s "CPU
silent") shows up here as steal. On this project's 2-vCPU development VM, one busy vCPU gets next
to none and two busy vCPUs lose about 0.1–0.3 % each, in slices of a host tick (~4 ms): more than
a 500 Hz loop's 0.1 % missed-period budget, whatever runs inside the guest.

- :func:`cpu_seconds` reads ``/proc/stat``: per CPU, busy / idle / steal seconds.
- :class:`StealMeter` is a context manager: per-CPU busy share and steal over its block.
- :func:`spinners` keeps the given CPUs fully busy (one pure busy-loop process each, normal
  priority), as a browser's software renderer does: the load under which the host steals.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
_SPIN = "while True: pass"


@dataclass(frozen=True)
class CpuSeconds:
    """One CPU's accumulated time since boot [s] (``/proc/stat``: user..softirq, idle+iowait, steal)."""

    busy: float
    idle: float
    steal: float


def cpu_seconds(path: str = "/proc/stat") -> dict[int, CpuSeconds]:
    """Per-CPU busy / idle / steal seconds since boot, keyed by CPU number ({} where unreadable)."""
    out: dict[int, CpuSeconds] = {}
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except OSError:
        return out
    for line in lines:
        name, *vals = line.split()
        if not name.startswith("cpu") or name == "cpu":
            continue
        v = [int(x) for x in vals] + [0] * 8
        user, nice, system, idle, iowait, irq, softirq, steal = v[:8]
        out[int(name[3:])] = CpuSeconds(
            busy=(user + nice + system + irq + softirq) * _TICK_S,
            idle=(idle + iowait) * _TICK_S,
            steal=steal * _TICK_S,
        )
    return out


@dataclass
class StealMeter:
    """Steal and busy share per CPU over a ``with`` block or from ``start()`` to ``stop()``
    (tick resolution: ``1/SC_CLK_TCK`` s).

    After the block: ``steal_ms[cpu]`` [ms] and ``busy_pct[cpu]`` [%, of the CPU's accounted time].
    """

    steal_ms: dict[int, float] = field(default_factory=dict)
    busy_pct: dict[int, float] = field(default_factory=dict)

    def __enter__(self) -> StealMeter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> StealMeter:
        """Begin the window (also what ``with`` does)."""
        self._start = cpu_seconds()
        return self

    def stop(self) -> None:
        """End the window and fill ``steal_ms`` and ``busy_pct``."""
        end = cpu_seconds()
        for cpu, a in self._start.items():
            b = end.get(cpu)
            if b is None:
                continue
            busy, idle, steal = b.busy - a.busy, b.idle - a.idle, b.steal - a.steal
            total = busy + idle + steal
            self.steal_ms[cpu] = steal * 1e3
            self.busy_pct[cpu] = 100.0 * busy / total if total > 0 else float("nan")

    def summary(self) -> str:
        """``"cpu0 12 ms (100 % busy), cpu1 0 ms (3 % busy)"``, or a note when nothing was read."""
        if not self.steal_ms:
            return "not available (no per-CPU /proc/stat)"
        return ", ".join(
            f"cpu{c} {self.steal_ms[c]:.0f} ms ({self.busy_pct[c]:.0f} % busy)" for c in sorted(self.steal_ms)
        )


@contextlib.contextmanager
def spinners(cpus: list[int]) -> Iterator[list[int]]:
    """Keep each CPU in ``cpus`` 100 % busy (a busy-loop process pinned to it) for the block;
    yields the processes' pids."""
    procs = []
    try:
        for c in cpus:
            procs.append(subprocess.Popen([sys.executable, "-c", _SPIN]))
            os.sched_setaffinity(procs[-1].pid, {c})
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()
