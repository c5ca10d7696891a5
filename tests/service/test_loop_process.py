"""The control loop in its own process: requests over the pipe, state through shared memory,
the e-stop flag, and what happens when either process dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q
from workstation.service.errors import NotHolderError, ServiceError
from workstation.service.loop_process import ControlProcess

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def q0() -> list[float]:
    return docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()  # computed once here so children skip the IK


@pytest.fixture
def proc(q0: list[float]) -> Iterator[ControlProcess]:
    p = ControlProcess(rate_hz=250.0, q0=q0)
    p.start()
    yield p
    p.stop()


def test_requests_and_state_cross_the_process_boundary(proc: ControlProcess) -> None:
    assert proc.running and proc.pid != os.getpid()
    first = proc.snapshot()
    assert first.mode == "disabled" and first.holder is None
    with pytest.raises(NotHolderError, match="take control first"):
        proc.enable("a")
    proc.take_control("a")
    assert proc.holder == "a"
    with pytest.raises(NotHolderError, match="held by a"):
        proc.take_control("b")
    proc.enable("a")
    target = np.asarray(first.model_tip_m) + [0.0, 0.002, 0.0]
    proc.set_target("a", target)
    wait_until(lambda: float(np.linalg.norm(proc.snapshot().model_tip_m - target)) < 1e-4, 10, "the tip at the target")
    snap = proc.snapshot()
    assert snap.enabled and snap.holder == "a" and snap.status == "solved"
    np.testing.assert_allclose(snap.target_m, target, atol=1e-12)
    seen = [s for s in proc.snapshots_since(first.seq) if s.seq <= snap.seq]
    assert [s.seq for s in seen] == list(range(first.seq + 1, snap.seq + 1))  # every period, in order
    assert max(s.rcm_distance_m for s in seen) <= snap.eps_m
    new = proc.update_settings("a", tip_speed_max_m_s=0.01)
    assert new.tip_speed_max_m_s == 0.01 and proc.settings.tip_speed_max_m_s == 0.01
    with pytest.raises(ServiceError, match="tip_speed"):
        proc.update_settings("a", tip_speed_max_m_s=-1.0)
    path_id = proc.run_path("a", [snap.model_tip_m, snap.model_tip_m + [0.0, 0.0, 0.001]], 0.005)
    wait_until(lambda: proc.path_outcome(path_id) is not None, 10, "the path's end")
    assert proc.path_outcome(path_id) == ("done", 1.0)
    proc.release_control("a")
    assert proc.holder is None
    wait_until(lambda: not proc.snapshot().enabled, 2, "motion disabled on release")


def test_estop_flag_latches_without_the_pipe(proc: ControlProcess) -> None:
    proc.take_control("a")
    proc.enable("a")
    before = proc.snapshot().seq
    proc._ring.request_estop()  # only the shared-memory flag, as if the pipe were stuck
    wait_until(lambda: proc.snapshot().estop, 2, "the e-stop latched")
    latched = next(s for s in proc.snapshots_since(before) if s.estop)
    assert latched.seq - before <= 2  # within the next two periods
    assert not latched.enabled and latched.mode == "estop"
    with pytest.raises(ServiceError, match="reset it first"):
        proc.enable("a")
    proc.reset_estop("a")
    wait_until(lambda: not proc.snapshot().estop, 2, "the reset")
    proc.enable("a")
    assert proc.snapshot().estop is False


def test_a_dead_control_process_is_reported_and_refuses_requests(proc: ControlProcess) -> None:
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGKILL)
    wait_until(lambda: not proc.running, 5, "the child to die")
    snap = proc.snapshot()
    assert snap.mode == "estop" and not snap.enabled and "exited" in snap.fault
    with pytest.raises(ServiceError, match="not running"):
        proc.take_control("a")
    proc.estop("a")  # still safe to press
    proc.client_disconnected("a")  # and to disconnect


def test_a_stalled_loop_is_reported(proc: ControlProcess) -> None:
    assert proc.snapshot().fault == ""
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGSTOP)  # frozen, as if something held its GIL
    try:
        wait_until(lambda: "stalled" in proc.snapshot().fault, 3, "the stall to show")
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    wait_until(lambda: proc.snapshot().fault == "", 3, "the loop back")


def test_the_child_stops_when_its_parent_dies(q0: list[float], tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import time
            from workstation.service.loop_process import ControlProcess

            if __name__ == "__main__":
                p = ControlProcess(rate_hz=125.0, q0={q0!r})
                p.start()
                print(p.pid, flush=True)
                time.sleep(60)
            """
        )
    )
    parent = subprocess.Popen(
        [sys.executable, str(script)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        assert parent.stdout is not None
        child_pid = int(parent.stdout.readline())
        os.kill(child_pid, 0)  # alive
        parent.kill()
        parent.wait(5)

        def gone() -> bool:
            try:
                os.kill(child_pid, 0)
            except ProcessLookupError:
                return True
            # a zombie re-parented to init also counts as gone
            with open(f"/proc/{child_pid}/stat") as f:
                return f.read().split()[2] == "Z"

        wait_until(gone, 5, "the orphaned control process to exit")
    finally:
        parent.kill()


def test_a_child_that_cannot_start_says_why(q0: list[float]) -> None:
    with pytest.raises(ServiceError, match=r"rate must be in \[1, 1000\] Hz"):
        ControlProcess(rate_hz=0.0, q0=q0)
    p = ControlProcess(rate_hz=125.0, hole_index=7, q0=q0)  # checked by the service in the child
    with pytest.raises(ServiceError, match=r"could not start: .*hole index must be in 0\.\.2"):
        p.start()
    assert not p.running
    other = (DEFAULT_ANATOMY.lesion_hole + 1) % len(DEFAULT_ANATOMY.holes())
    p = ControlProcess(rate_hz=125.0, hole_index=other, q0=q0)
    with pytest.raises(ServiceError, match=r"q0 is not docked in .*mm from the hole's center"):
        p.start()


def test_the_holders_heartbeat_does_not_wait_for_the_request_pipe(proc: ControlProcess) -> None:
    """A heartbeat is a write to shared memory, not a pipe call: while the pipe is taken for 1.2 s
    (a slow request), the holder's beats every 0.1 s keep motion enabled; a non-holder's are refused."""
    proc.take_control("a")
    proc.enable("a")
    with pytest.raises(NotHolderError, match="held by a"):
        proc.heartbeat("b")
    seq = proc.snapshot().seq
    taken = threading.Event()

    def slow_request() -> None:
        with proc._rpc_lock:  # every pipe call waits meanwhile
            taken.set()
            time.sleep(1.2)

    busy = threading.Thread(target=slow_request)
    busy.start()
    taken.wait(5.0)
    while busy.is_alive():
        proc.heartbeat("a")
        time.sleep(0.1)
    snaps = proc.snapshots_since(seq)
    assert len(snaps) > 200 and all(s.enabled for s in snaps), next(s.stop_reason for s in snaps if not s.enabled)
    assert max(s.heartbeat_age_s for s in snaps) < 0.3
