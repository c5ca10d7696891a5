"""Real-time scheduling and CPU placement for the control loop and the workstation's threads.

- ``try_fifo`` / ``set_normal``: the calling thread's policy (SCHED_FIFO or back to normal);
- ``scheduled``: a block whose calling thread, and the threads it starts, run at a policy;
- ``pin_to_cpu``, ``threads_off_cpu``, ``other_cpus``: CPU affinity;
- ``IdlePoller``: a SCHED_IDLE process that keeps the loop's CPU from idling, because an idle
  vCPU in a VM wakes late for the loop's timer; it keeps that CPU 100 % busy, so ``auto`` turns
  it on only in a VM and at rates that need it (``resolve_idle_poll``, ``IDLE_POLL_AUTO_HZ``).

Linux scheduling policy and affinity are per thread and inherited by the threads a thread
starts. Why the poller and the placement: ``docs/scheduling.md``.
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


def try_fifo(priority: int | None) -> str:
    """Ask for SCHED_FIFO at ``priority`` (1..99) for the calling thread; returns how it is now
    scheduled: ``"SCHED_FIFO 40"``, ``"normal"`` (``priority`` None) or ``"normal (SCHED_FIFO
    refused: ...)"``."""
    if priority is None:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"normal (SCHED_FIFO refused: {exc})"
    return f"SCHED_FIFO {priority}"


def set_normal() -> None:
    """The calling thread back to normal (SCHED_OTHER) scheduling; no error if refused."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


@contextlib.contextmanager
def scheduled(policy: int, priority: int | None, report: list[str] | None = None) -> Iterator[bool]:
    """The calling thread, and the threads it starts inside the block, run at ``policy``
    (``os.SCHED_FIFO`` / ``os.SCHED_RR``) and ``priority``; the calling thread gets its own policy
    back on exit. Yields whether the OS granted it (``priority`` None: no change, False).
    Appends what happened (``"SCHED_RR 1"``, or why not) to ``report``."""
    name = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(policy, str(policy))
    before = None
    if priority is not None:
        try:
            before = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, policy, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            before = None
            if report is not None:
                report.append(f"{name} refused: {exc}")
        else:
            if report is not None:
                report.append(f"{name} {priority}")
    try:
        yield before is not None
    finally:
        if before is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, before[0], before[1])


#: The choices of ``--idle-poll`` (serve and the benchmarks); see ``resolve_idle_poll``.
IDLE_POLL_CHOICES = ("auto", "on", "off")
#: Lowest loop rate [Hz] at which ``auto`` starts the poller inside a VM: below it a late vCPU
#: wake-up (3–6 ms) fits in the period's slack (8 ms at 125 Hz), above it it is a missed period.
IDLE_POLL_AUTO_HZ = 250.0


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


def resolve_idle_poll(choice: str, rate_hz: float, in_vm: bool | None = None) -> bool:
    """``on`` / ``off`` / ``auto`` (``IDLE_POLL_CHOICES``) → whether to poll for a loop at
    ``rate_hz``; ``auto``: inside a VM (``in_vm``, default ``running_in_vm()``) and at
    ``IDLE_POLL_AUTO_HZ`` or more. ``ValueError`` otherwise."""
    if choice == "on":
        return True
    if choice == "off":
        return False
    if choice == "auto":
        return rate_hz >= IDLE_POLL_AUTO_HZ and (running_in_vm() if in_vm is None else in_vm)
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
