"""The loop's faults as the workstation process sees them through the real control process: an
exception in a period shows as mode "fault" with its message and refuses enabling; a loop thread
that ends makes the control process exit, and the proxy never shows it enabled."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from functools import partial

import numpy as np
import pytest

from tests.safety.drivers import PLANT_ERROR, robot_with_signals
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import EXIT_LOOP_DIED, ControlProcess

A = "holder"


@pytest.fixture
def moving() -> Iterator[ControlProcess]:
    q0 = docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()
    p = ControlProcess(rate_hz=250.0, robot=partial(robot_with_signals, q0))
    p.start()
    p.take_control(A)
    p.enable(A)
    p.set_target(A, np.asarray(p.snapshot().model_tip_m) + [0.0, 0.003, 0.0])
    wait_until(lambda: p.snapshot().mode == "tracking", 2, "motion")
    yield p
    p.stop()


def test_an_exception_in_the_child_loop_shows_and_refuses_enabling(moving: ControlProcess) -> None:
    proc = moving
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGUSR1)  # the cable's readings raise what the plant raised for one count
    snap = wait_until(lambda: (s := proc.snapshot()).mode == "fault" and s, 2, "the loop fault")
    assert not snap.enabled and f"control loop error in read: ValueError: {PLANT_ERROR}" in snap.fault
    seq = snap.seq
    wait_until(lambda: proc.snapshot().seq > seq + 20, 2, "the loop publishing on")
    assert proc.running and proc.snapshot().mode == "fault"
    with pytest.raises(ServiceError, match="cannot enable motion: control loop error in read"):
        proc.enable(A)


def test_a_loop_thread_that_ends_ends_the_control_process_and_says_why(moving: ControlProcess) -> None:
    proc = moving
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGUSR2)  # a SystemExit in the loop thread: not caught by the period
    wait_until(lambda: not proc.running, 5, "the control process to exit")
    assert proc._proc is not None and proc._proc.exitcode == EXIT_LOOP_DIED
    snap = proc.snapshot()
    assert snap.mode == "estop" and not snap.enabled
    assert f"exited (code {EXIT_LOOP_DIED})" in snap.fault
    assert "the control loop thread stopped: SystemExit: injected" in snap.fault
    with pytest.raises(ServiceError, match="not running"):
        proc.enable(A)
