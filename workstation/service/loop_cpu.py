"""The control loop's CPU: pin the loop process to one CPU and, optionally, keep that CPU awake.

Why (measured on a 2-vCPU Firecracker VM, ``benchmarks/loop_jitter.py`` and kernel tracing):
a sleeping 500 Hz loop leaves its vCPU idle between periods; the guest then halts the vCPU
(``HLT``) and the host wakes it for the loop's timer only when its own scheduler gets round to
it. The trace shows the timer interrupt (``hrtimer_wakeup``) arriving 3–6 ms late on an idle
vCPU: every such period is missed, and that is most of the VM's "floor" of missed periods.

A vCPU that never idles does not halt. ``IdlePoller`` is a tiny process pinned to the loop's
CPU at ``SCHED_IDLE``: it only runs when nothing else on that CPU wants to, so it takes no time
from other programs in the guest (any normal task preempts it at once, the SCHED_FIFO loop
above all), but the CPU stays busy and the timer arrives on time. This is the user-space
equivalent of the ``idle=poll`` kernel option recommended for real-time KVM guests. It costs
one CPU's worth of host time (and power on bare metal, where it is not needed: a bare-metal
CPU wakes from idle in microseconds). So ``ControlProcess`` leaves it off unless asked, and
``workstation serve --idle-poll auto`` (the default) turns it on only inside a VM
(``running_in_vm``).

The poller dies with the process that started it (``PR_SET_PDEATHSIG``), so a killed control
process never leaves a spinning process behind.

Keep everything else off the loop's CPU (``threads_off_cpu`` for the workstation's own threads;
``taskset`` or a cpuset for other programs, a browser on the same machine above all). With two
software-rendered browsers free to run on it, the VM's host withheld that vCPU often enough for
0.08–0.14 % of the periods to be missed; with the browsers on the other CPU, 0.01–0.14 %,
median 0.03 % (``benchmarks/loop_jitter.py``, with and without ``--browsers-anywhere``).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator

#: The poller: pin, drop to SCHED_IDLE, die with the parent, spin. ``argv``: cpu, parent pid.
_POLLER = r"""
import ctypes, os, signal, sys
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
libc = ctypes.CDLL(None, use_errno=True)
libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG: go when the parent thread goes
if os.getppid() != parent:
    sys.exit(0)
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
sys.stdout.write("polling\n"); sys.stdout.flush()
while True:
    for _ in range(1000000):
        pass
    if os.getppid() != parent:
        break
"""


#: The choices of ``--idle-poll`` (serve and the benchmarks); see ``resolve_idle_poll``.
IDLE_POLL_CHOICES = ("auto", "on", "off")


def other_cpus(cpu: int | None) -> list[int]:
    """The CPUs this thread may use other than ``cpu``, ascending (all of them for None)."""
    return sorted(os.sched_getaffinity(0) - {cpu})


@contextlib.contextmanager
def threads_off_cpu(cpu: int | None) -> Iterator[None]:
    """Threads started in the block run on every allowed CPU but ``cpu`` (None, or no other CPU:
    no change). Linux affinity is per thread and inherited at creation: this sets the calling
    thread's and gives it its own back afterwards."""
    before = os.sched_getaffinity(0)
    others = set(other_cpus(cpu))
    if cpu is None or not others or others == before:
        yield
        return
    os.sched_setaffinity(0, others)
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def running_in_vm(cpuinfo: str = "/proc/cpuinfo", hypervisor: str = "/sys/hypervisor/type") -> bool:
    """True if this Linux runs under a hypervisor: the x86 ``hypervisor`` CPU flag, or Xen's
    ``/sys/hypervisor/type``. (Other architectures' VMs read as bare metal: then ask explicitly.)"""
    try:
        with open(cpuinfo) as f:
            for line in f:
                if line.startswith("flags") and "hypervisor" in line.split(":", 1)[-1].split():
                    return True
    except OSError:
        pass
    return os.path.exists(hypervisor)


def resolve_idle_poll(choice: str) -> bool:
    """``on`` / ``off`` / ``auto`` (on inside a VM; ``IDLE_POLL_CHOICES``) → whether to poll;
    ``ValueError`` otherwise."""
    if choice == "on":
        return True
    if choice == "off":
        return False
    if choice == "auto":
        return running_in_vm()
    raise ValueError(f"idle poll must be auto, on or off, not {choice!r}")


def available_cpus() -> list[int]:
    """The CPUs this process may run on, ascending."""
    return sorted(os.sched_getaffinity(0))


def default_loop_cpu() -> int:
    """The last CPU this process may use (CPU 0 usually takes more of the machine's interrupts)."""
    return available_cpus()[-1]


def check_cpu(cpu: int) -> int:
    """``cpu`` if this process may run on it; otherwise ``ValueError`` naming the allowed ones."""
    cpus = available_cpus()
    if isinstance(cpu, bool) or not isinstance(cpu, int) or cpu not in cpus:
        raise ValueError(f"loop CPU {cpu!r} is not one this process may use (allowed: {cpus})")
    return cpu


def pin_to_cpu(cpu: int, whole_process: bool = False) -> None:
    """Pin the calling thread (and the threads it starts from now on) to ``cpu``; with
    ``whole_process`` every thread the process already has as well (e.g. the BLAS pool that
    importing numpy starts)."""
    cpu = check_cpu(cpu)
    tids = [int(t) for t in os.listdir("/proc/self/task")] if whole_process else []
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):  # a thread that has just ended
            os.sched_setaffinity(tid, {cpu})
    os.sched_setaffinity(0, {cpu})


class IdlePoller:
    """A ``SCHED_IDLE`` spinning process pinned to ``cpu`` that keeps it from idling (see module doc).

    Start it from a thread that lives as long as the poller should (the poller dies with that
    thread, ``PR_SET_PDEATHSIG``); ``stop`` ends it at once.
    """

    def __init__(self, cpu: int) -> None:
        self.cpu = check_cpu(cpu)
        self._proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the poller and wait until it runs; ``RuntimeError`` if it could not start."""
        if self._proc is not None:
            return
        proc = subprocess.Popen(
            [sys.executable, "-c", _POLLER, str(self.cpu), str(os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        line = proc.stdout.readline()  # "polling" once pinned and at SCHED_IDLE
        if line.strip() != "polling":
            err = proc.stderr.read() if proc.stderr is not None else ""
            proc.kill()
            proc.wait(timeout_s)
            raise RuntimeError(f"the idle poller did not start: {err.strip() or 'no output'}")
        self._proc = proc

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self) -> None:
        """End the poller (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        proc.wait(5.0)
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()
