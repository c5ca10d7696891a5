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
    """

    q_rad: FloatArray
    stamp_s: float
    link: LinkState
    fault: str = ""
    robot_mode: str = "sim"
    safety_mode: str = "normal"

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
    """

    position_m: float
    stamp_s: float
    link: LinkState
    fault: str = ""

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the measurement arrived."""
        return (time.monotonic() if now_s is None else now_s) - self.stamp_s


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
