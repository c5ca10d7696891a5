"""The robot as the control loop sees it: one arm driver + one cable driver, combined.

``read()`` joins the two latest states into ``q`` (6 joints [rad] + cable [m]) and says whether
both links are usable; ``command(q)`` splits ``q`` between them. The tip position is *estimated*
with the physical snake model (``SnakePlant``) at the measured ``q``, placed by the UR5 DH model —
in simulation that is the plant itself; on hardware there is no tip sensor, so the same estimate
is shown (and labelled so in the docs).

``motion_refusal`` gives the operator-facing reason motion must not be enabled (or None); the
service asks it on ``enable`` and every period while enabled, and stops at once when it is not
None (a lost link, a protective stop, a drive fault, a stale measurement, a sensor value out of
its range). ``read`` never raises for a measured value: a cable position a count outside
0..max is clamped (``CABLE_READ_TOLERANCE_M``), anything further or not finite is a named fault.

A simulated world (``sim.world_robot``) adds a tip sensor (its samples come with each ``read``),
the true tip instead of the estimate, and docking by hand (``dock_by_hand``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from workstation.core import FloatArray, TipSample
from workstation.hardware.base import ArmDriver, ArmState, CableDriver, CableState, LinkState
from workstation.kinematics import RobotModel, SnakePlant

_USABLE = (LinkState.READY, LinkState.MOVING)
log = logging.getLogger(__name__)

#: How far a measured cable position may lie outside the plant's range 0..q_max and still count
#: as in range (clamped for display) [m]: the drive's zero offset and the counts round a reading
#: at either end by a count or so (20 nm on the lab drive). Beyond it the reading is a fault.
CABLE_READ_TOLERANCE_M = 1e-6


@dataclass(frozen=True, slots=True)
class RobotState:
    """Both devices' latest measurements, combined.

    Attributes:
        q: 6 joints [rad] + cable [m]. Shape (7,), read-only.
        tip_m: estimated tip (plant model at ``q``) in the world [m]. Shape (3,), read-only.
        arm: the arm's own state.
        cable: the cable drive's own state.
        fault: why the robot cannot move now ("" when both links are usable and every measured
            value is in its range).
        tip_samples: the tip sensor's samples delivered since the last ``read`` (none without one).
    """

    q: FloatArray
    tip_m: FloatArray
    arm: ArmState
    cable: CableState
    fault: str
    tip_samples: tuple[TipSample, ...] = ()


class TipSensorDriver(Protocol):
    """A tip sensor: the frame it reports in (``core.SENSOR_FRAMES``) and the samples delivered since the last call."""

    frame: str

    def samples(self) -> list[TipSample]: ...


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


def link_fault(arm: ArmState, cable: CableState) -> str:
    """Why the links forbid motion now, or "" (pure; the service shows this text). Staleness is
    the drivers' own check: a stale stream is already a FAULT link."""
    reasons = []
    if arm.link not in _USABLE:
        reasons.append(f"arm link {arm.link.value}" + (f": {arm.fault}" if arm.fault else ""))
    elif arm.safety_mode not in ("normal", "reduced"):
        reasons.append(f"arm safety mode {arm.safety_mode}")
    elif arm.robot_mode not in ("running", "sim"):
        reasons.append(f"arm robot mode {arm.robot_mode}")
    if cable.link not in _USABLE:
        reasons.append(f"cable link {cable.link.value}" + (f": {cable.fault}" if cable.fault else ""))
    return "; ".join(reasons)


class RobotIO:
    """Arm + cable drivers behind one ``read`` / ``command``.

    Args:
        arm, cable: the drivers (simulated or network).
        kinematics: the coupled model (places the plant's tip; checks docking).
        plant: the physical snake model for the tip estimate (a new one if None).
        q_tolerance_rad: largest joint difference between the arm's ``actual_q`` and the last
            commanded/expected ``q`` that still allows enabling [rad].
        kind: "sim" or "hardware" (shown to the operator).
        cable_tolerance_m: how far outside the plant's cable range a reading is clamped rather
            than a fault [m] (``CABLE_READ_TOLERANCE_M``).
        tip_sensor: a tip sensor (None: none fitted).
        true_tip: the tip as it truly is, instead of the plant estimate (a simulated world) [m].
        hand_dock: docking by hand, ``(q_nominal, hole_m, axis, insertion_m) → q`` (a simulated world).
    """

    def __init__(
        self,
        arm: ArmDriver,
        cable: CableDriver,
        kinematics: RobotModel,
        plant: SnakePlant | None = None,
        q_tolerance_rad: float = 0.01,
        kind: str = "sim",
        cable_tolerance_m: float = CABLE_READ_TOLERANCE_M,
        tip_sensor: TipSensorDriver | None = None,
        true_tip: Callable[[], FloatArray] | None = None,
        hand_dock: Callable[[FloatArray, FloatArray, FloatArray, float], FloatArray] | None = None,
    ) -> None:
        self.tip_sensor = tip_sensor
        self._true_tip = true_tip
        self._hand_dock = hand_dock
        self.arm = arm
        self.cable = cable
        self.kinematics = kinematics
        self.plant = plant or SnakePlant()
        self.q_tolerance_rad = q_tolerance_rad
        self.kind = kind
        self.cable_tolerance_m = float(cable_tolerance_m)
        self.commands = 0
        self._tip_cache: tuple[bytes, FloatArray] | None = None  # (q bytes, tip): one entry
        self._latched: dict[str, str] = {}  # device → what latch_estop() latched on it, until reset()
        self._last_finite_q: FloatArray | None = None  # shown in place of a non-finite reading

    def connect(self) -> None:
        """Connect both drivers (blocking; failures leave the link in FAULT with the reason)."""
        self.arm.connect()
        self.cable.connect()

    def read(self) -> RobotState:
        """The latest combined state (never blocks beyond the drivers' short locks)."""
        a = self.arm.state()
        c = self.cable.state()
        q, sensor_fault = self._checked_q(np.concatenate([a.q_rad, [c.position_m]]))
        samples = tuple(self.tip_sensor.samples()) if self.tip_sensor is not None else ()
        fault = "; ".join(r for r in (link_fault(a, c), sensor_fault) if r)
        if self._true_tip is not None:
            return RobotState(_frozen(q), _frozen(self._true_tip()), a, c, fault, samples)
        key = q.tobytes()
        if self._tip_cache is None or self._tip_cache[0] != key:  # the loop reads the same q twice a period
            T = self.kinematics.T_world_snakebase(q)
            self._tip_cache = (key, _frozen(T[:3, :3] @ self.plant.tip(float(q[6])) + T[:3, 3]))
        return RobotState(_frozen(q), self._tip_cache[1], a, c, fault, samples)

    def _checked_q(self, q: FloatArray) -> tuple[FloatArray, str]:
        """``q`` (shape (7,)) made safe to evaluate, and why the reading forbids motion ("" if it does not).

        A non-finite value shows as its last finite reading; the cable is clamped into the plant's
        range 0..q_max, silently within ``cable_tolerance_m``, else with a fault naming the value."""
        reasons = []
        bad = ~np.isfinite(q)
        if bad.any():
            names = [f"arm joint {j + 1}" if j < 6 else "cable position" for j in np.flatnonzero(bad)]
            reasons.append(f"{', '.join(names)} read {q[bad][0]} (not a finite number)")
            last = self._last_finite_q
            q = np.where(bad, 0.0 if last is None else last, q)
        else:
            self._last_finite_q = q.copy()
        q_max = self.plant.params.q_max_m
        cable = float(q[6])
        if not 0.0 <= cable <= q_max:
            if not -self.cable_tolerance_m <= cable <= q_max + self.cable_tolerance_m:
                reasons.append(f"cable position {cable * 1e3:.4g} mm is outside 0..{q_max * 1e3:g} mm")
            q = q.copy()
            q[6] = min(max(cable, 0.0), q_max)
        return q, "; ".join(reasons)

    def command(self, q: FloatArray) -> None:
        """Send ``q`` (shape (7,)): joints to the arm, the cable to its drive."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"command must be 7 finite numbers, got {q}")
        self.commands += 1
        self.arm.command(q[:6])
        self.cable.command(float(q[6]))

    def place(self, q: FloatArray) -> None:
        """Simulation only: put the simulated arm and cable at ``q`` (re-docking)."""
        move_arm = getattr(self.arm, "move_to", None)
        move_cable = getattr(self.cable, "move_to", None)
        if self.kind != "sim" or move_arm is None or move_cable is None:
            raise RuntimeError("only a simulated robot can be placed")
        move_arm(np.asarray(q, dtype=float)[:6])
        move_cable(float(q[6]))

    @property
    def docks_by_hand(self) -> bool:
        """Whether docking is done by hand here (a simulated world): ``dock_by_hand`` then puts the
        true shaft in the true hole, and the workstation registers the hole from its model there."""
        return self._hand_dock is not None

    def dock_by_hand(
        self, q_nominal: FloatArray, hole_m: FloatArray, axis: FloatArray, insertion_m: float
    ) -> FloatArray:
        """Simulation in a world only: dock as the surgeon would, near ``q_nominal`` (the model's docked
        configuration), into the hole believed at ``hole_m`` along ``axis``; returns the configuration."""
        if self._hand_dock is None:
            raise RuntimeError("only a simulated world docks by hand")
        q = np.asarray(self._hand_dock(q_nominal, hole_m, axis, insertion_m), dtype=float)
        self.place(q)
        return q

    def hold(self) -> None:
        """Stop both devices where they are (the cable halts; the arm's servo stops). The cable
        first: its halt only posts a frame, while the arm's servoStop blocks a few periods. Both
        are told even if the first raises; then the first error is raised."""
        _each(self.cable.hold, self.arm.hold)

    def latch_estop(self) -> str:
        """Latch the e-stop on the robot side too: the drive's quick stop first (it only posts a
        frame), then the arm's (a protective stop: about a controller cycle).

        The loop calls it every period while the e-stop is latched; a device is latched once, and
        again only when its link is usable again (someone reset it meanwhile). Returns what is
        latched, e.g. "cable: drive quick stop (…); arm: UR protective stop" (logged when new).
        """
        for name, dev in (("cable", self.cable), ("arm", self.arm)):
            if name not in self._latched or dev.state().link in _USABLE:
                self._latched[name] = dev.latch_estop()
                log.warning("e-stop latched robot-side: %s: %s", name, self._latched[name])
        return "; ".join(f"{k}: {v}" for k, v in self._latched.items())

    def reset(self) -> None:
        """Try to clear faults on both (may block: reconnects). Never on the loop thread. The
        robot-side e-stop latches are forgotten afterwards (the next e-stop latches both again)."""
        if self.arm.state().link not in _USABLE or self.arm.state().safety_mode not in ("normal", "reduced"):
            self.arm.reset()
        if self.cable.state().link not in _USABLE:
            self.cable.reset()
        self._latched = {}

    def close(self) -> None:
        """Hold, then release both links (each step runs even if an earlier one raised). The cable
        first: its close switches the drive's watch of our heartbeat off, and the arm's close then
        holds the GIL for about a second (ur_rtde's destructors), which would starve that heartbeat."""
        _each(self.hold, self.cable.close, self.arm.close)

    def motion_refusal(self, q_expected: FloatArray | None = None) -> str | None:
        """Why motion must not be enabled now, or None.

        Args:
            q_expected: the configuration the model believes in, shape (7,); if given, the arm's
                measured joints must agree within ``q_tolerance_rad``.
        """
        st = self.read()
        if st.fault:
            return st.fault
        if q_expected is not None:
            dq = np.abs(np.asarray(st.q[:6]) - np.asarray(q_expected)[:6])
            j = int(np.argmax(dq))
            if dq[j] > self.q_tolerance_rad:
                return (
                    f"the arm's joint {j + 1} is {np.degrees(dq[j]):.2f}° from the model "
                    f"(tolerance {np.degrees(self.q_tolerance_rad):.2f}°)"
                )
        return None


def _each(*steps: Callable[[], None]) -> None:
    """Run every step; then raise the first step's exception, if any (a device left running is worse)."""
    first: Exception | None = None
    for step in steps:
        try:
            step()
        except Exception as exc:
            first = first or exc
    if first is not None:
        raise first
