"""What every driver offers the control loop: explicit link states and a timestamped latest state.

Two drivers make up the robot: the **arm** (6 UR5 joints [rad]) and the **cable** (the snake's
cable displacement ``q_sdm`` [m]). Both the simulation and the network drivers (ur_rtde,
CANopen) implement these protocols. Rules for implementers:

- ``connect()`` may block (handshakes); the control process calls it before the loop starts,
  never a UI thread. It leaves the link READY or FAULT (with ``fault`` saying why).
- ``state()`` never blocks beyond a short lock: it returns the latest measurement, stamped with
  ``time.monotonic()`` of its arrival, so the loop can tell a stale link (``age_s``).
- ``command(...)`` never blocks the loop beyond its budget (≤ 0.2 ms); it raises nothing — a
  failed send shows up as a FAULT state.
- ``hold()`` stops commanding and brings the device to rest where it is (``servoStop`` for the
  arm, a halt for the cable); ``close()`` releases the link. Both are safe to call in any state.
- ``latch_estop()`` latches a stop in the device itself (the software e-stop, robot-side: a UR
  protective stop, a drive quick stop), leaves the link FAULT until ``reset()`` and returns what
  it latched; it is called on the loop's thread, so it blocks at most about a controller cycle.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

from workstation.core import FloatArray


class LinkState(StrEnum):
    """Connection state of one device."""

    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    READY = "ready"  # connected, not being commanded
    MOVING = "moving"  # connected, commands streaming
    FAULT = "fault"  # see ``fault``; needs a reset / reconnect


@dataclass(frozen=True, slots=True)
class ArmState:
    """Latest arm measurement.

    Attributes:
        q_rad: measured joint angles (``actual_q``) [rad]. Shape (6,).
        stamp_s: ``time.monotonic()`` when it arrived [s].
        link: link state.
        fault: why the link is in FAULT (or another reason motion must not be enabled); "" if none.
        robot_mode: the robot's own mode as reported (e.g. "running"; "sim" in simulation).
        safety_mode: the robot's safety mode as reported (e.g. "normal", "protective_stop").
        late: late episodes since construction: times the newest package was older than the
            stream's late bound while the link was up (not a fault; a silence beyond the lost
            bound is one).
        gap_max_s: the largest age of the newest package seen while the link was up [s].
    """

    q_rad: FloatArray
    stamp_s: float
    link: LinkState
    fault: str = ""
    robot_mode: str = "sim"
    safety_mode: str = "normal"
    late: int = 0
    gap_max_s: float = 0.0

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the measurement arrived."""
        return (time.monotonic() if now_s is None else now_s) - self.stamp_s


@dataclass(frozen=True, slots=True)
class CableState:
    """Latest cable-drive measurement.

    Attributes:
        position_m: measured cable displacement [m] (0 = straight snake).
        stamp_s: ``time.monotonic()`` when it arrived [s].
        link: link state.
        fault: why the link is in FAULT; "" if none.
        late: late episodes of the status stream and the drive's heartbeat since construction
            (each older than 2 of its periods while the link was up; not a fault).
        gap_max_s: the largest age of the newest status seen while the link was up [s].
    """

    position_m: float
    stamp_s: float
    link: LinkState
    fault: str = ""
    late: int = 0
    gap_max_s: float = 0.0

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the measurement arrived."""
        return (time.monotonic() if now_s is None else now_s) - self.stamp_s


class GapMeter:
    """Late vs lost, the *late* half: how often a stream's newest sample was late, and the largest age.

    ``observe(age_s)`` takes the age of the newest sample each time a driver looks while its link
    is up; an episode of ages above ``late_after_s`` counts once in ``late`` (a late packet, not
    a fault: the driver's lost bound judges that). Not thread-safe: call it under the driver's lock.
    """

    def __init__(self, late_after_s: float) -> None:
        self.late_after_s = late_after_s
        self.late = 0
        self.gap_max_s = 0.0
        self._in_late = False

    def observe(self, age_s: float) -> None:
        if age_s > self.gap_max_s:
            self.gap_max_s = age_s
        if age_s > self.late_after_s:
            if not self._in_late:
                self.late += 1
                self._in_late = True
        else:
            self._in_late = False

    def settle(self) -> None:
        """The stream restarts (connect, reset): the next late sample is a new episode."""
        self._in_late = False


class ArmDriver(Protocol):
    """The UR5 arm as the control loop sees it."""

    def connect(self) -> None: ...
    def state(self) -> ArmState: ...
    def command(self, q_rad: FloatArray) -> None:
        """Stream the next joint target [rad], shape (6,), to be reached within one period."""
        ...

    def hold(self) -> None: ...
    def latch_estop(self) -> str:
        """Latch a stop on the robot itself (protective stop, or the program stopped); what was latched."""
        ...

    def reset(self) -> None:
        """Try to clear a fault (reconnect if the link was lost)."""
        ...

    def close(self) -> None: ...


class CableDriver(Protocol):
    """The cable motor as the control loop sees it."""

    def connect(self) -> None: ...
    def state(self) -> CableState: ...
    def command(self, position_m: float) -> None:
        """Send the next cable target [m] (the driver enforces its own 0..max range too)."""
        ...

    def hold(self) -> None: ...
    def latch_estop(self) -> str:
        """Quick-stop the drive and latch it until ``reset()``; what was latched."""
        ...

    def reset(self) -> None:
        """Try to clear a fault (fault reset on the drive, or reconnect)."""
        ...

    def close(self) -> None: ...
