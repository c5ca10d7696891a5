"""A hold halts the cable before the arm's servoStop, which blocks a few periods on the real
arm: the drive's halt must not wait for it (the fault campaign measured the halt 3.4–5.2 ms
after a fault at 500 Hz with the arm first, 0.5–0.9 ms with the cable first)."""

from __future__ import annotations

import time

from tests.safety.drivers import faulty_robot
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q

SERVO_STOP_S = 0.05  # a servoStop that blocks like a slow controller's


def test_hold_halts_the_cable_before_the_arm_blocks_in_servostop() -> None:
    robot, arm, cable = faulty_robot(docked_q(DEFAULT_ANATOMY.lesion_hole).tolist())
    told: dict[str, float] = {}
    arm_hold, cable_hold = arm.hold, cable.hold

    def slow_arm_hold() -> None:
        time.sleep(SERVO_STOP_S)
        told["arm"] = time.monotonic()
        arm_hold()

    def cable_hold_timed() -> None:
        told["cable"] = time.monotonic()
        cable_hold()

    arm.hold = slow_arm_hold  # type: ignore[method-assign]
    cable.hold = cable_hold_timed  # type: ignore[method-assign]
    t0 = time.monotonic()
    robot.hold()
    assert arm.holds == 1 and cable.holds == 1  # both told
    assert told["cable"] - t0 < SERVO_STOP_S / 5, "the cable's halt waited for the arm's servoStop"
    assert told["cable"] < told["arm"]
