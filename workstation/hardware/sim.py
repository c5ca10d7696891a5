"""Simulated drivers: an ideal position-servo UR5 and cable motor (the default, no hardware).

Each reaches the commanded position at once (before the next ``state()``), as in the headless
simulation. They implement ``ArmDriver`` / ``CableDriver`` like the network drivers, including
link states, so the control service treats simulation and hardware alike, and latch the e-stop
as the hardware does (``latch_estop``: a protective stop, a quick stop). ``inject_fault`` is
for tests of the service's fault handling.

In a world (``serve --world``), ``SimWorld`` holds the plant (``kinematics.world.WorldPlant``) on
the loop's clock: the arm lags its command and reads noisy, the snake has the world's cable
hysteresis, a tip sensor delivers samples (``SimTipSensor``), and docking puts the true shaft in
the true hole (``world_robot``). Only these drivers hold the world.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from workstation.core import FloatArray, TipSample
from workstation.hardware.base import ArmState, CableState, LinkState
from workstation.kinematics.world import World, WorldPlant, WorldSpec


class SimWorld:
    """A world's plant behind one lock, on a clock (default ``time.perf_counter``, the loop's).

    Args:
        spec: the world.
        cup_center_m: the believed cup center [m] (the registration's center). Shape (3,).
        q0: start configuration, shape (7,) (``dock`` puts it in the hole).
        clock: the time source [s].
    """

    def __init__(
        self, spec: WorldSpec, cup_center_m: FloatArray, q0: FloatArray, clock: Callable[[], float] = time.perf_counter
    ) -> None:
        self.world = World(spec, cup_center_m)
        self._clock = clock
        self._lock = threading.Lock()
        self.plant = WorldPlant(self.world, q0, clock())

    def measured_q(self) -> FloatArray:
        """The encoders now (joints with noise, and the cable). Shape (7,)."""
        with self._lock:
            return self.plant.measured_q(self._clock())

    def command_arm(self, q6: FloatArray) -> None:
        with self._lock:
            self.plant.command_arm(q6, self._clock())

    def hold_arm(self) -> None:
        """The servo stops where the arm is."""
        with self._lock:
            self.plant.command_arm(self.plant.q_true, self._clock())

    def command_cable(self, q_m: float) -> None:
        with self._lock:
            self.plant.command_cable(q_m)

    def place(self, q: FloatArray) -> None:
        """Put the arm and cable at ``q`` (the cable at rest there)."""
        with self._lock:
            self.plant.advance(self._clock())
            self.plant.place(q)

    def samples(self) -> list[TipSample]:
        """The tip sensor's samples delivered by now (none without a sensor)."""
        with self._lock:
            return self.plant.samples(self._clock())

    def tip_anatomy(self) -> FloatArray:
        """The true tip in the anatomy's (registered) coordinates [m]: where it is relative to the
        anatomy as the workstation draws it. Shape (3,)."""
        with self._lock:
            self.plant.advance(self._clock())
            return self.world.anatomy_point(self.plant.tip())

    def dock(self, q_nominal: FloatArray, hole_m: FloatArray, axis: FloatArray, insertion_m: float) -> FloatArray:
        """Docking by hand (freedrive): the true shaft through the true hole of the believed ``hole_m``,
        ``axis``, starting from the nominal docked ``q_nominal``; the robot is placed there. Shape (7,)."""
        w = self.world
        q = w.dock(np.asarray(q_nominal, dtype=float), w.true_point(hole_m), w.true_axis(axis), insertion_m)
        self.place(q)
        return q


class SimTipSensor:
    """The world's tip sensor as a driver: ``samples()`` returns what arrived since the last call."""

    def __init__(self, world: SimWorld) -> None:
        sensor = world.plant.sensor
        if sensor is None:
            raise ValueError("the world has no tip sensor")
        self.frame = sensor.frame
        self._world = world

    def samples(self) -> list[TipSample]:
        return self._world.samples()


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


class SimArm:
    """Ideal UR5 servo. Args: q0_rad: start joints [rad], shape (6,); world: the world's arm
    (lag, encoder noise) instead of the ideal one."""

    def __init__(self, q0_rad: FloatArray, world: SimWorld | None = None) -> None:
        q = np.asarray(q0_rad, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q0_rad must be 6 finite numbers, got {q0_rad}")
        self._lock = threading.Lock()
        self._state = ArmState(_frozen(q), time.monotonic(), LinkState.DISCONNECTED)
        self.commands = 0
        self._world = world

    def connect(self) -> None:
        with self._lock:
            self._state = ArmState(self._state.q_rad, time.monotonic(), LinkState.READY)

    def state(self) -> ArmState:
        with self._lock:
            st = self._state
        q = st.q_rad if self._world is None else _frozen(self._world.measured_q()[:6])
        # the simulated link is always fresh while connected
        return ArmState(q, time.monotonic(), st.link, st.fault, st.robot_mode, st.safety_mode)

    def command(self, q_rad: FloatArray) -> None:
        q = np.asarray(q_rad, dtype=float)
        with self._lock:
            if self._state.link not in (LinkState.READY, LinkState.MOVING):
                return
            if q.shape != (6,) or not np.all(np.isfinite(q)):
                self._state = ArmState(self._state.q_rad, time.monotonic(), LinkState.FAULT, f"bad command {q_rad}")
                return
            self.commands += 1
            self._state = replace(self._state, q_rad=_frozen(q), stamp_s=time.monotonic(), link=LinkState.MOVING)
            if self._world is not None:
                self._world.command_arm(q)

    def move_to(self, q_rad: FloatArray) -> None:
        """Place the simulated arm (re-docking in simulation): no motion model, it is there."""
        q = np.asarray(q_rad, dtype=float)
        with self._lock:
            self._state = replace(self._state, q_rad=_frozen(q), stamp_s=time.monotonic())

    def hold(self) -> None:
        with self._lock:
            if self._state.link is LinkState.MOVING:
                self._state = replace(self._state, stamp_s=time.monotonic(), link=LinkState.READY)
                if self._world is not None:
                    self._world.hold_arm()

    def latch_estop(self) -> str:
        """A protective stop, as the UR driver's: FAULT and safety mode "protective_stop" until ``reset``."""
        with self._lock:
            st = self._state
            if st.link in (LinkState.DISCONNECTED, LinkState.CONNECTING):
                return "nothing latched (the simulated arm is not connected)"
            fault = st.fault if st.link is LinkState.FAULT else "e-stop latched robot-side: simulated protective stop"
            self._state = ArmState(st.q_rad, time.monotonic(), LinkState.FAULT, fault, st.robot_mode, "protective_stop")
        return "simulated protective stop"

    def reset(self) -> None:
        """Clear a fault or a protective stop (as unlocking it on the robot would)."""
        with self._lock:
            self._state = ArmState(self._state.q_rad, time.monotonic(), LinkState.READY)

    def close(self) -> None:
        with self._lock:
            self._state = replace(self._state, stamp_s=time.monotonic(), link=LinkState.DISCONNECTED)

    def inject_fault(self, reason: str) -> None:
        """Tests: put the link into FAULT (``reset`` clears it)."""
        with self._lock:
            st = self._state
            self._state = ArmState(st.q_rad, time.monotonic(), LinkState.FAULT, reason, st.robot_mode, st.safety_mode)

    def set_safety_mode(self, safety_mode: str) -> None:
        """Tests: report a safety mode, e.g. "protective_stop" (the link stays up; ``reset`` or
        "normal" clears it)."""
        with self._lock:
            st = self._state
            self._state = ArmState(st.q_rad, time.monotonic(), st.link, st.fault, st.robot_mode, safety_mode)


class SimCable:
    """Ideal cable motor. Args: position_m: start cable displacement [m]; max_m: range [m];
    world: the world's snake follows the motor (its cable's hysteresis)."""

    def __init__(self, position_m: float = 0.0, max_m: float = 0.009, world: SimWorld | None = None) -> None:
        if not (math.isfinite(position_m) and 0.0 <= position_m <= max_m):
            raise ValueError(f"position_m must be in [0, {max_m}] m, got {position_m}")
        self.max_m = max_m
        self._lock = threading.Lock()
        self._state = CableState(float(position_m), time.monotonic(), LinkState.DISCONNECTED)
        self.commands = 0
        self._world = world

    def connect(self) -> None:
        with self._lock:
            self._state = CableState(self._state.position_m, time.monotonic(), LinkState.READY)

    def state(self) -> CableState:
        with self._lock:
            st = self._state
        return CableState(st.position_m, time.monotonic(), st.link, st.fault)

    def command(self, position_m: float) -> None:
        with self._lock:
            if self._state.link not in (LinkState.READY, LinkState.MOVING):
                return
            if not (math.isfinite(position_m) and 0.0 <= position_m <= self.max_m + 1e-12):
                return  # the driver enforces the range too: an out-of-range target is not sent
            self.commands += 1
            self._state = CableState(float(position_m), time.monotonic(), LinkState.MOVING)
            if self._world is not None:
                self._world.command_cable(float(position_m))

    def move_to(self, position_m: float) -> None:
        with self._lock:
            self._state = CableState(float(position_m), time.monotonic(), self._state.link)

    def hold(self) -> None:
        with self._lock:
            if self._state.link is LinkState.MOVING:
                self._state = CableState(self._state.position_m, time.monotonic(), LinkState.READY)

    def latch_estop(self) -> str:
        """A quick stop, as the CANopen driver's: FAULT (no more motion) until ``reset``."""
        with self._lock:
            st = self._state
            if st.link in (LinkState.DISCONNECTED, LinkState.CONNECTING):
                return "nothing latched (the simulated cable is not connected)"
            fault = st.fault if st.link is LinkState.FAULT else "e-stop latched robot-side: simulated quick stop"
            self._state = CableState(st.position_m, time.monotonic(), LinkState.FAULT, fault)
        return "simulated quick stop"

    def reset(self) -> None:
        with self._lock:
            self._state = CableState(self._state.position_m, time.monotonic(), LinkState.READY)

    def close(self) -> None:
        with self._lock:
            self._state = CableState(self._state.position_m, time.monotonic(), LinkState.DISCONNECTED)

    def inject_fault(self, reason: str) -> None:
        """Tests: put the link into FAULT (``reset`` clears it)."""
        with self._lock:
            self._state = CableState(self._state.position_m, time.monotonic(), LinkState.FAULT, reason)


def world_robot(
    spec: WorldSpec, cup_center_m: FloatArray, q0: FloatArray, kinematics: Any, plant: Any = None
) -> tuple[Any, SimWorld]:
    """A simulated robot in a world: ``RobotIO`` with the world's arm, cable and tip sensor, whose
    tip is the true one (in the anatomy's coordinates) and which docks by hand (``SimWorld.dock``).
    Connected. Returns it and the ``SimWorld``."""
    from workstation.hardware.robot_io import RobotIO

    q0 = np.asarray(q0, dtype=float)
    world = SimWorld(spec, cup_center_m, q0)
    sensor = SimTipSensor(world) if world.plant.sensor is not None else None
    robot = RobotIO(
        SimArm(q0[:6], world),
        SimCable(float(q0[6]), world=world),
        kinematics,
        plant,
        tip_sensor=sensor,
        true_tip=world.tip_anatomy,
        hand_dock=world.dock,
    )
    robot.connect()
    return robot, world
