"""The software e-stop also latches on the robot side, in the period it latches: a protective stop
on the arm and a quick stop on the cable drive, each named in the fault; the operator's reset
clears them. In simulation (the loop ticked directly) and on both peers (the control process)."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.hardware.peers import ur_stats
from tests.safety.rig import RPDO, STATUS, A, Rig, statusword
from tests.support.wait import wait_until
from workstation.hardware import cia402 as c
from workstation.hardware.base import LinkState
from workstation.hardware.sim import SimArm
from workstation.service.control_service import ControlService


def _enabled_sim() -> ControlService:
    svc = ControlService(rate_hz=125.0)
    svc.take_control(A)
    svc.enable(A)
    svc.tick()
    return svc


def test_an_estop_latches_both_devices_in_its_period_and_the_reset_clears_them() -> None:
    svc = _enabled_sim()
    svc.estop(A)
    snap = svc.tick()
    arm, cable = svc.robot_io.arm.state(), svc.robot_io.cable.state()
    assert arm.link is LinkState.FAULT and arm.safety_mode == "protective_stop"
    assert cable.link is LinkState.FAULT
    assert snap.mode == "estop" and not snap.enabled
    assert "simulated protective stop" in snap.fault and "simulated quick stop" in snap.fault, snap.fault
    svc.reset_estop(A)
    snap = svc.tick()
    assert snap.fault == "" and svc.robot_io.arm.state().safety_mode == "normal"
    svc.enable(A)
    assert svc.tick().enabled


def test_a_device_reset_behind_a_latched_estop_is_latched_again() -> None:
    svc = _enabled_sim()
    svc.estop(A)
    svc.tick()
    svc.robot_io.cable.reset()  # someone clears the drive while the e-stop is still latched
    assert svc.robot_io.cable.state().link is LinkState.READY
    svc.tick()
    assert svc.robot_io.cable.state().link is LinkState.FAULT


def test_the_orderly_shutdown_closes_the_drivers_instead_of_latching() -> None:
    """The control process stops with ``estop("control link lost")`` and then closes the drivers
    (servoStop, halt): no protective stop the operator would have to unlock for the next session."""
    svc = _enabled_sim()
    svc.estop("control link lost")
    snap = svc.tick()
    assert snap.mode == "estop" and snap.fault == ""
    assert svc.robot_io.arm.state().safety_mode == "normal"


class _CountingArm(SimArm):
    latches = 0

    def latch_estop(self) -> str:
        self.latches += 1
        return super().latch_estop()


def test_each_device_is_latched_once_per_estop_and_the_text_says_what() -> None:
    svc = _enabled_sim()
    q = svc.robot_io.arm.state().q_rad
    arm = _CountingArm(q)
    arm.connect()
    svc.robot_io.arm = arm
    svc.estop(A)
    for _ in range(5):
        svc.tick()
    assert arm.latches == 1
    assert svc.robot_io.latch_estop() == "cable: simulated quick stop; arm: simulated protective stop"
    svc.reset_estop(A)
    svc.tick()
    svc.estop(A)
    svc.tick()
    assert arm.latches == 2  # a new e-stop latches again


# ------------------------------------------------------------------------------ on the peers
@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


def test_on_the_peers_an_estop_protective_stops_the_arm_and_quick_stops_the_drive(rig: Rig) -> None:
    svc, log = rig.svc, rig.log
    assert svc is not None and log is not None
    rig.track()
    t_estop = time.time()
    svc.estop(A)

    def quick_stopped() -> float | None:
        return next(
            (ts for ts, d in log.since(t_estop, STATUS) if c.state_name(statusword(d)) == "QUICK STOP ACTIVE"), None
        )

    t_qs = wait_until(quick_stopped, 2, "the drive's quick stop")
    shown = wait_until(lambda: "protective" in (f := svc.snapshot().fault) and f, 2, "the latch in the fault")
    stats = ur_stats(rig.host)
    print(f"\ne-stop → drive quick stop on the bus after {(t_qs - t_estop) * 1e3:.1f} ms; fault: {shown}")
    assert t_qs - t_estop < 0.5  # at the e-stop, not later (a loose bound for a loaded machine)
    assert stats["safety_mode"] == 3 and stats["protective_stops"] == 1  # the UR's own safety system
    assert "cable link fault: e-stop latched robot-side: drive quick stop" in shown, shown
    assert "arm link fault: e-stop latched robot-side: UR protective stop" in shown, shown
    # After its quick stop the master sends the drive nothing but quick stops (no halt, no target):
    # either would be "enable operation" and take the drive out of its stop.
    time.sleep(0.2)
    cws = [struct.unpack_from("<H", d)[0] for ts, d in log.since(t_estop, RPDO)]
    first = cws.index(c.CMD_QUICK_STOP)
    assert set(cws[first:]) == {c.CMD_QUICK_STOP}, [hex(w) for w in cws[first:]]
    svc.reset_estop(A)  # the holder resets: unlock the protective stop, enable the drive
    wait_until(rig.links_ready, 15, "both links ready again", state=lambda: svc.snapshot().fault)
    svc.enable(A)
    target = np.asarray(svc.snapshot().model_tip_m) + [0.0, 0.0, 0.001]
    svc.set_target(A, target)
    wait_until(lambda: float(np.linalg.norm(svc.snapshot().model_tip_m - target)) < 2e-4, 10, "motion again")
