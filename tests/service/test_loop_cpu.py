"""The loop's CPU: pinning, the SCHED_IDLE poller that keeps the CPU awake, and that it never
outlives the process that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.service.pollers import pollers
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.core.realtime import (
    IDLE_POLL_AUTO_HZ,
    IdlePoller,
    available_cpus,
    check_cpu,
    default_loop_cpu,
    resolve_idle_poll,
    running_in_vm,
    threads_off_cpu,
)
from workstation.service.docking import docked_q
from workstation.service.loop_process import ControlProcess

REPO = Path(__file__).resolve().parents[2]


def _gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(") ")[-1].startswith("Z"):  # exited, not yet reaped
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.02)
    return False


def test_check_cpu_names_the_allowed_cpus() -> None:
    cpus = available_cpus()
    assert check_cpu(cpus[0]) == cpus[0]
    assert default_loop_cpu() == cpus[-1]
    for bad in (max(cpus) + 1, -1, True):
        with pytest.raises(ValueError, match=r"allowed: \["):
            check_cpu(bad)  # type: ignore[arg-type]


def test_poller_is_pinned_at_sched_idle_and_stops() -> None:
    cpu = default_loop_cpu()
    poller = IdlePoller(cpu)
    poller.start()
    try:
        pid = poller.pid
        assert pid is not None and poller.running
        assert os.sched_getaffinity(pid) == {cpu}
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        with open(f"/proc/{pid}/stat") as f:
            utime_before = int(f.read().split(") ")[-1].split()[11])
        time.sleep(0.5)
        with open(f"/proc/{pid}/stat") as f:
            utime_after = int(f.read().split(") ")[-1].split()[11])
        assert utime_after > utime_before  # it spins when the CPU is otherwise idle
    finally:
        poller.stop()
    assert not poller.running and _gone(pid, 5.0)
    poller.stop()  # idempotent


def test_poller_dies_with_a_killed_parent() -> None:
    code = textwrap.dedent(
        """
        import sys, time
        from workstation.core.realtime import IdlePoller, default_loop_cpu
        p = IdlePoller(default_loop_cpu())
        p.start()
        print(p.pid, flush=True)
        time.sleep(60)
        """
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert parent.stdout is not None
        poller_pid = int(parent.stdout.readline())
        assert not _gone(poller_pid, 0.2)
        parent.send_signal(signal.SIGKILL)
        parent.wait(5)
        assert _gone(poller_pid, 5.0), "the poller outlived its killed parent"
    finally:
        parent.kill()
        parent.wait(5)


def test_control_process_pinned_with_a_poller() -> None:
    cpu = default_loop_cpu()
    p = ControlProcess(rate_hz=250.0, q0=docked_q(DEFAULT_ANATOMY.lesion_hole).tolist(), idle_poll=True)
    assert p.loop_cpu == cpu
    p.start()
    try:
        child = p.pid
        assert child is not None
        assert p.scheduling.endswith(f"CPU {cpu}, idle-poll"), p.scheduling
        assert os.sched_getaffinity(child) == {cpu}
        found = pollers(child)
        assert len(found) == 1 and os.sched_getaffinity(found[0]) == {cpu}
        seq = p.snapshot().seq
        time.sleep(0.2)
        assert p.snapshot().seq > seq  # the loop runs
    finally:
        p.stop()
    assert _gone(found[0], 5.0), "the poller outlived the control process"


def test_control_process_refuses_a_cpu_it_may_not_use() -> None:
    with pytest.raises(ValueError, match="loop CPU 4096"):
        ControlProcess(rate_hz=125.0, loop_cpu=4096)


def test_running_in_vm_reads_the_hypervisor_flag(tmp_path: Path) -> None:
    vm, metal = tmp_path / "vm", tmp_path / "metal"
    vm.write_text("processor\t: 0\nflags\t\t: fpu vme sse2 hypervisor avx\n")
    metal.write_text("processor\t: 0\nflags\t\t: fpu vme sse2 avx\nmodel name\t: hypervisor-lake\n")
    nothing = str(tmp_path / "none")
    assert running_in_vm(str(vm), nothing) is True
    assert running_in_vm(str(metal), nothing) is False
    assert running_in_vm(nothing, nothing) is False
    (tmp_path / "xen").write_text("xen\n")
    assert running_in_vm(str(metal), str(tmp_path / "xen")) is True


def test_auto_polls_only_inside_a_vm_and_at_rates_that_need_it() -> None:
    assert resolve_idle_poll("auto", 125.0, in_vm=True) is False  # plain serve: never a CPU kept busy
    assert resolve_idle_poll("auto", IDLE_POLL_AUTO_HZ - 1.0, in_vm=True) is False
    assert resolve_idle_poll("auto", IDLE_POLL_AUTO_HZ, in_vm=True) is True
    assert resolve_idle_poll("auto", 500.0, in_vm=True) is True
    assert resolve_idle_poll("auto", 500.0, in_vm=False) is False  # bare metal wakes in microseconds
    assert resolve_idle_poll("auto", 500.0) is running_in_vm()
    for rate in (125.0, 500.0):
        assert resolve_idle_poll("on", rate) is True and resolve_idle_poll("off", rate) is False
    with pytest.raises(ValueError, match="auto, on or off"):
        resolve_idle_poll("yes", 125.0)


def test_the_ready_line_says_what_the_poller_costs() -> None:
    from workstation.app.serve import idle_poll_cost

    assert idle_poll_cost(False, None) == ""
    assert "keeps CPU 1 100 % busy" in idle_poll_cost(True, 1) and "--idle-poll off" in idle_poll_cost(True, 1)


def _affinity_of_a_new_thread() -> set[int]:
    import threading

    seen: list[set[int]] = []
    t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
    t.start()
    t.join()
    return seen[0]


@pytest.mark.skipif(len(available_cpus()) < 2, reason="needs two CPUs")
def test_threads_started_off_the_loop_cpu_avoid_it_and_the_caller_gets_its_cpus_back() -> None:
    before = os.sched_getaffinity(0)
    cpu = default_loop_cpu()
    with threads_off_cpu(cpu):
        inside = _affinity_of_a_new_thread()
    assert inside == before - {cpu}
    assert os.sched_getaffinity(0) == before
    with threads_off_cpu(None):
        assert _affinity_of_a_new_thread() == before


def test_threads_off_the_only_cpu_stay_where_they_are() -> None:
    before = os.sched_getaffinity(0)
    only = min(before)
    os.sched_setaffinity(0, {only})
    try:
        with threads_off_cpu(only):  # no other CPU: nowhere else to go
            assert _affinity_of_a_new_thread() == {only}
    finally:
        os.sched_setaffinity(0, before)


@pytest.mark.skipif(len(available_cpus()) < 2, reason="needs two CPUs")
def test_the_workstation_threads_keep_off_a_pinned_loop_cpu(tmp_path: Path) -> None:
    from workstation.app.serve import start_workstation

    cpu = default_loop_cpu()
    ws = start_workstation(port=0, rate_hz=125.0, loop_cpu=cpu, recordings_dir=str(tmp_path))
    try:
        scene_tid = ws.viewer._thread.native_id  # type: ignore[attr-defined]
        assert cpu not in os.sched_getaffinity(scene_tid)
        child = ws.service.pid
        assert child is not None
        assert all(os.sched_getaffinity(int(t)) == {cpu} for t in os.listdir(f"/proc/{child}/task"))
        assert cpu in os.sched_getaffinity(0)  # the caller keeps its CPUs
    finally:
        ws.close()
