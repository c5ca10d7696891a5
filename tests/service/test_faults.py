"""The service's safety behaviour when a device fails (simulated drivers with injected faults):
motion stops at once, the fault shows, enabling is refused with the reason, reset recovers."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.core.state import Mode
from workstation.hardware.sim import SimArm, SimCable
from workstation.service.control_service import ControlService
from workstation.service.errors import ServiceError

A = "browser-1"


@pytest.fixture
def moving() -> ControlService:
    svc = ControlService(rate_hz=125.0, deadman_s=None)  # ticks driven by hand: no deadman
    svc.take_control(A)
    svc.enable(A)
    snap = svc.snapshot()
    side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
    svc.set_target(A, snap.model_tip_m + 0.004 * side / np.linalg.norm(side))
    for _ in range(5):
        assert svc.tick().mode == Mode.TRACKING.value
    return svc


def _arm(svc: ControlService) -> SimArm:
    assert isinstance(svc.robot_io.arm, SimArm)
    return svc.robot_io.arm


def _cable(svc: ControlService) -> SimCable:
    assert isinstance(svc.robot_io.cable, SimCable)
    return svc.robot_io.cable


def test_a_lost_arm_link_stops_motion_in_the_same_period(moving: ControlService) -> None:
    svc = moving
    arm_cmds = _arm(svc).commands
    _arm(svc).inject_fault("no RTDE data for 2 periods")
    snap = svc.tick()
    assert snap.mode == Mode.FAULT.value and not snap.enabled
    assert snap.arm_link == "fault" and "no RTDE data" in snap.fault
    for _ in range(5):
        svc.tick()
    assert _arm(svc).commands == arm_cmds  # nothing commanded after the fault
    with pytest.raises(ServiceError, match="cannot enable motion: arm link fault: no RTDE data"):
        svc.enable(A)
    svc.reset_estop(A)  # the operator's reset also asks the drivers to clear faults
    snap = svc.tick()
    assert snap.fault == "" and snap.mode == Mode.DISABLED.value
    svc.enable(A)
    assert svc.tick().enabled


def test_a_cable_fault_holds_the_arm_too(moving: ControlService) -> None:
    svc = moving
    arm_cmds, q_before = _arm(svc).commands, svc.snapshot().q
    _cable(svc).inject_fault("drive error 0x8611 (following error)")
    snap = svc.tick()
    assert not snap.enabled and snap.cable_link == "fault" and "0x8611" in snap.fault
    for _ in range(5):
        snap = svc.tick()
    assert _arm(svc).commands == arm_cmds
    np.testing.assert_array_equal(snap.q, q_before)
    svc.reset_estop(A)
    assert svc.tick().fault == ""
    svc.enable(A)


def test_a_protective_stop_stops_motion_and_is_resumable(moving: ControlService) -> None:
    svc = moving
    _arm(svc).set_safety_mode("protective_stop")
    snap = svc.tick()
    assert not snap.enabled and snap.arm_link == "moving" and "protective_stop" in snap.fault
    with pytest.raises(ServiceError, match="protective_stop"):
        svc.enable(A)
    _arm(svc).set_safety_mode("normal")  # cleared on the robot by the operator
    assert svc.tick().fault == ""
    svc.enable(A)
    assert svc.tick().enabled


def test_enable_is_refused_when_the_shaft_is_not_in_the_hole() -> None:
    svc = ControlService(rate_hz=125.0)
    svc.take_control(A)
    q = np.array(svc.snapshot().q)
    q[0] += 0.05  # base joint: the shaft swings centimetres away from the hole
    _arm(svc).move_to(q[:6])
    svc.tick()
    with pytest.raises(ServiceError, match=r"mm from .*center .*not docked"):
        svc.enable(A)
    assert not svc.tick().enabled
