"""The loop never dies: an exception in any stage of a period holds the robot, shows a fault with
its message (mode "fault"), refuses enabling until reset, and the loop goes on publishing at its
period; a sensor value a count outside its range is clamped, further out it is a named fault."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest

from tests.safety.drivers import PLANT_ERROR, FaultyArm, FaultyCable, faulty_robot
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.core.state import Mode
from workstation.hardware.robot_io import RobotIO
from workstation.kinematics import RobotModel, load_default
from workstation.service.control_service import ControlService
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError

A = "holder"


@pytest.fixture(scope="module")
def q0() -> list[float]:
    return docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()


class Rig:
    """A service on injectable drivers, enabled and tracking a target 4 mm away."""

    def __init__(self, q0: list[float]) -> None:
        self.robot, self.arm, self.cable = faulty_robot(q0)
        self.svc = ControlService(rate_hz=125.0, robot_io=self.robot)
        self.svc.take_control(A)
        self.svc.enable(A)
        snap = self.svc.snapshot()
        side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
        self.target = np.asarray(snap.model_tip_m) + 0.004 * side / np.linalg.norm(side)
        self.svc.set_target(A, self.target)
        for _ in range(3):
            assert self.svc.tick().mode == Mode.TRACKING.value

    def sent(self) -> tuple[int, int]:
        """Commands the arm and the cable acted on so far."""
        return self.arm.commands, self.cable.commands


@pytest.fixture
def rig(q0: list[float]) -> Rig:
    return Rig(q0)


class Once:
    """A callable that raises ``exc`` on its first call, then does what ``then`` does."""

    def __init__(self, exc: Exception, then: Callable[..., object] = lambda *a, **k: None) -> None:
        self.exc, self.then, self.calls = exc, then, 0

    def __call__(self, *args: object, **kwargs: object) -> object:
        self.calls += 1
        if self.calls == 1:
            raise self.exc
        return self.then(*args, **kwargs)


def _inject(rig: Rig, stage: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Make the next period raise in ``stage`` (a driver, the controller, a listener: the real loop)."""
    svc = rig.svc
    if stage == "requests":
        svc.add_pre_tick(Once(RuntimeError("pre-tick hook failed")))
    elif stage == "read":
        rig.cable.fail("state", ValueError(PLANT_ERROR), times=1)
    elif stage == "reference":
        monkeypatch.setattr(svc, "_next_reference", Once(FloatingPointError("reference overflow"), svc._next_reference))
    elif stage == "step":
        monkeypatch.setattr(svc.controller, "step", Once(np.linalg.LinAlgError("singular KKT"), svc.controller.step))
    elif stage == "command":
        rig.cable.fail("command", OSError("CAN send failed: no buffer space"), times=1)
    elif stage == "publish":
        monkeypatch.setattr(svc.model, "rcm_distance", Once(ValueError("bad hole"), svc.model.rcm_distance))
    elif stage == "listeners":
        svc.add_listener(Once(MemoryError("ring write failed")))
    else:  # pragma: no cover
        raise AssertionError(stage)


STAGES = ["requests", "read", "reference", "step", "command", "publish", "listeners"]
MESSAGES = {
    "requests": "RuntimeError: pre-tick hook failed",
    "read": f"ValueError: {PLANT_ERROR}",
    "reference": "FloatingPointError: reference overflow",
    "step": "LinAlgError: singular KKT",
    "command": "OSError: CAN send failed",
    "publish": "ValueError: bad hole",
    "listeners": "MemoryError: ring write failed",
}


@pytest.mark.parametrize("stage", STAGES)
def test_an_exception_in_any_stage_holds_the_robot_and_latches_a_fault(
    rig: Rig, stage: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    svc = rig.svc
    holds = rig.arm.holds, rig.cable.holds
    _inject(rig, stage, monkeypatch)
    before = svc.snapshot().seq
    snap = svc.tick()  # does not raise
    assert snap.mode == Mode.FAULT.value and not snap.enabled, snap
    assert f"control loop error in {stage}: {MESSAGES[stage]}" in snap.fault
    assert snap.seq > before and svc.snapshot() is snap
    assert rig.arm.holds > holds[0] and rig.cable.holds > holds[1]  # servoStop and halt
    sent = rig.sent()
    for _ in range(5):  # the loop goes on: publishing, commanding nothing, the fault latched
        snap = svc.tick()
        assert snap.mode == Mode.FAULT.value and MESSAGES[stage] in snap.fault
    assert rig.sent() == sent
    with pytest.raises(ServiceError, match=f"cannot enable motion: control loop error in {stage}"):
        svc.enable(A)
    svc.reset_estop(A)
    snap = svc.tick()
    assert snap.fault == "" and snap.mode == Mode.DISABLED.value
    svc.enable(A)
    svc.set_target(A, rig.target)
    snap = wait_until(lambda: (s := svc.tick()).mode == Mode.IDLE.value and s, 5, "the target reached after the reset")
    assert float(np.linalg.norm(snap.model_tip_m - rig.target)) < 1e-4


def test_a_fault_every_period_keeps_the_loop_at_its_rate(rig: Rig) -> None:
    svc = rig.svc
    svc.start(fifo_priority=None)
    try:
        rig.cable.fail("state", ValueError(PLANT_ERROR))  # every period from now on
        wait_until(lambda: svc.snapshot().mode == Mode.FAULT.value, 2, "the fault")
        sent, first = rig.sent(), svc.snapshot()
        time.sleep(0.4)
        last = svc.snapshot()
        assert last.mode == Mode.FAULT.value and PLANT_ERROR in last.fault and not last.enabled
        periods = last.seq - first.seq
        assert periods >= 0.4 * 125 * 0.5, periods  # still publishing (a loaded machine: at least half the rate)
        assert rig.sent() == sent and svc.running
        rig.cable.heal()
        wait_until(lambda: svc.snapshot().seq > last.seq + 2, 2, "more periods")
        assert svc.snapshot().mode == Mode.FAULT.value  # latched until the reset
        svc.reset_estop(A)
        wait_until(lambda: svc.snapshot().mode == Mode.DISABLED.value, 2, "the reset")
    finally:
        svc.stop()


def test_a_loop_thread_that_ends_shows_motion_off_and_holds(rig: Rig) -> None:
    svc = rig.svc
    svc.start(fifo_priority=None)
    try:
        holds = rig.arm.holds, rig.cable.holds
        rig.cable.fail("state", SystemExit("injected"))  # not an Exception: the thread ends
        wait_until(lambda: not svc.running, 2, "the loop thread to end")
        snap = svc.snapshot()
        assert snap.mode == Mode.FAULT.value and not snap.enabled
        assert "the control loop thread stopped: SystemExit: injected" in snap.fault
        assert rig.arm.holds > holds[0] and rig.cable.holds > holds[1]
        with pytest.raises(ServiceError, match="control loop thread stopped.*restart the workstation"):
            svc.enable(A)
    finally:
        svc.stop()


def test_a_failing_hold_still_halts_the_other_device(rig: Rig) -> None:
    rig.arm.fail("command", OSError("RTDE send failed"), times=1)
    rig.arm.fail("hold", OSError("servoStop failed"), times=1)
    holds = rig.cable.holds
    snap = rig.svc.tick()
    assert snap.mode == Mode.FAULT.value
    assert "RTDE send failed" in snap.fault and "hold failed: OSError: servoStop failed" in snap.fault
    assert rig.cable.holds > holds  # the cable halted although the arm's hold raised


# ------------------------------------------------------------------------ sensor ranges ----------
@pytest.fixture
def robot(q0: list[float]) -> tuple[RobotIO, FaultyArm, FaultyCable]:
    return faulty_robot(q0)


@pytest.mark.parametrize(("reading_m", "shown_m"), [(-2.03e-8, 0.0), (0.00900002, 0.009)])
def test_a_cable_reading_one_count_off_its_range_is_clamped(robot, reading_m: float, shown_m: float) -> None:
    io, _arm, cable = robot
    cable.reading_m = reading_m
    st = io.read()
    assert st.fault == "" and st.q[6] == shown_m and np.all(np.isfinite(st.tip_m))


@pytest.mark.parametrize(
    ("reading_m", "fault"),
    [(-1.2e-3, "cable position -1.2 mm is outside 0..9 mm"), (0.0101, "cable position 10.1 mm is outside 0..9 mm")],
)
def test_a_cable_reading_beyond_the_tolerance_is_a_named_fault(robot, reading_m: float, fault: str) -> None:
    io, _arm, cable = robot
    cable.reading_m = reading_m
    st = io.read()
    assert st.fault == fault and 0.0 <= st.q[6] <= 0.009 and np.all(np.isfinite(st.tip_m))
    assert io.motion_refusal() == fault


def test_a_non_finite_reading_is_a_named_fault_shown_at_its_last_value(robot) -> None:
    io, _arm, cable = robot
    good = io.read()
    cable.reading_m = float("nan")
    st = io.read()
    assert st.fault == "cable position read nan (not a finite number)"
    assert st.q[6] == good.q[6] and np.all(np.isfinite(st.tip_m))


def test_encoder_readings_in_the_running_loop(rig: Rig) -> None:
    svc = rig.svc
    rig.cable.reading_m = -2.03e-8  # one count below 0: the loop goes on moving
    snap = svc.tick()
    assert snap.enabled and snap.mode == Mode.TRACKING.value and snap.fault == ""
    holds, sent = rig.arm.holds, rig.sent()
    rig.cable.reading_m = -1.2e-3  # a millimetre out: motion stops in this period, with the reason
    snap = svc.tick()
    assert not snap.enabled and snap.mode == Mode.FAULT.value
    assert snap.fault == "cable position -1.2 mm is outside 0..9 mm"
    assert rig.arm.holds == holds + 1
    for _ in range(3):
        svc.tick()
    assert rig.sent() == sent
    with pytest.raises(ServiceError, match="cannot enable motion: cable position -1.2 mm is outside"):
        svc.enable(A)


def test_the_tolerance_is_a_setting() -> None:
    io = RobotIO(FaultyArm([0.0] * 6), FaultyCable(0.0), RobotModel(load_default()), cable_tolerance_m=1e-9)
    io.connect()
    assert isinstance(io.cable, FaultyCable)
    io.cable.reading_m = -2.03e-8
    assert "outside 0..9 mm" in io.read().fault  # a tighter tolerance than one count: a fault
