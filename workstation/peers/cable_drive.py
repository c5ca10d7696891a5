"""The cable peer's drive model: a CiA 402 position drive without a bus.

- The CiA 402 state machine, driven by controlwords (:meth:`DriveModel.controlword`); a quick
  stop (controlword or the drive's own reaction, :meth:`DriveModel.quick_stop`) stops at once
  and stays in QUICK STOP ACTIVE (quick stop option codes 5..8) until "enable operation".
- Profile position (a rising edge of controlword bit 4 latches the pending target; "change set
  immediately" is always honoured), cyclic synchronous position (the target applies on
  arrival) and homing methods 35/37 (the current position becomes the home offset 0x607C).
- Position following at a speed limit ``v = min(0x6081, 0x607F)`` [counts/s] (0x607F alone in
  cyclic synchronous mode), no acceleration ramp; the software position limits 0x607D clamp
  every target.

Parameters (limits, velocities, homing method and offset) are read from the object dictionary
through ``param(index, subindex)``. Not thread-safe: the peer calls it under its lock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from workstation.hardware import cia402 as c

HOMING_METHODS = (35, 37)  # "current position is home" (EPOS2 and CiA 402-2 numbering)


@dataclass(frozen=True, slots=True)
class PeerStats:
    """What the peer has seen, for tests.

    Attributes:
        targets_acted_on: number of targets the drive latched (profile position) or applied
            (cyclic synchronous position) while OPERATION ENABLED.
        min_target_counts / max_target_counts: extremes of those targets as received, before
            the software limits clamp them [counts] (None before the first).
        last_target_counts: the latest such target [counts] (None before the first).
        max_speed_counts_s: the highest speed the model moved at [counts/s].
        quick_stops: how often the drive entered QUICK STOP ACTIVE.
    """

    targets_acted_on: int
    min_target_counts: int | None
    max_target_counts: int | None
    last_target_counts: int | None
    max_speed_counts_s: float
    quick_stops: int = 0


class DriveModel:
    """The drive's state, position and targets (see the module docstring).

    Args:
        param: reads a parameter ``(index, subindex)`` from the object dictionary.
        initial_position_counts: position actual at start [counts].
        homing_duration_s: how long a homing run takes [s].

    Attributes:
        position: position actual [counts] (a float: the model moves by fractions).
        state: the CiA 402 state name (a key of ``cia402.STATE_MASKS``).
        mode: mode of operation (0x6060 as written; the display 0x6061 shows the same).
        error_code: the error code 0x603F (0: none).
        speed: the speed of the last step [counts/s].
    """

    def __init__(
        self, param: Callable[[int, int], int], initial_position_counts: int = 0, homing_duration_s: float = 0.05
    ) -> None:
        self._param = param
        self.homing_duration_s = homing_duration_s
        self.position = float(initial_position_counts)
        self.state = "SWITCH ON DISABLED"
        self.mode = 0
        self.error_code = 0
        self.speed = 0.0
        self._target = float(initial_position_counts)
        self._cw = 0
        self._halted = False
        self._homing: float | None = None  # monotonic time the homing run ends
        self._homing_status = 0  # statusword bits 10/12/13 in homing mode
        self._setpoint_ack = False
        self._pending_target = initial_position_counts
        self._n_targets = 0
        self._min_target: int | None = None
        self._max_target: int | None = None
        self._last_target: int | None = None
        self._max_speed = 0.0
        self._quick_stops = 0

    # ------------------------------------------------------------------------------ inputs
    def set_mode(self, mode: int) -> None:
        """A write of the mode of operation (0x6060)."""
        self.mode = mode
        self._setpoint_ack = False
        self._homing_status = 0

    def set_target(self, value: int, defer_csp: bool = False) -> None:
        """A write of the target position (0x607A) [counts]; applied at once in cyclic synchronous
        mode unless ``defer_csp`` (then :meth:`apply_csp_target` applies it)."""
        self._pending_target = value
        if not defer_csp:
            self.apply_csp_target()

    def apply_csp_target(self) -> None:
        """Cyclic synchronous position, enabled and not halted: act on the pending target."""
        if self.mode == c.MODE_CYCLIC_SYNC_POSITION and self.state == "OPERATION ENABLED" and not self._halted:
            self._act_on_target(self._pending_target)

    def controlword(self, cw: int) -> None:
        """A write of the controlword (0x6040): state transitions, halt, set-point and homing start."""
        prev, self._cw = self._cw, cw
        rising = cw & ~prev
        state = self.state
        if state == "FAULT":
            if rising & c.CW_FAULT_RESET:
                self.error_code = 0
                self.state = "SWITCH ON DISABLED"
            return
        if cw & c.CW_FAULT_RESET:
            return
        command = c.command_name(cw)
        if command == "DISABLE VOLTAGE":
            self.state = "SWITCH ON DISABLED"
        elif command == "QUICK STOP":
            self.quick_stop()
        elif command == "SHUTDOWN":
            if state in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self.state = "READY TO SWITCH ON"
        elif command == "SWITCH ON":  # or disable operation
            if state in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                self.state = "SWITCHED ON"
        elif state in ("READY TO SWITCH ON", "SWITCHED ON", "QUICK STOP ACTIVE"):  # enable operation
            self.state = "OPERATION ENABLED"
            self._target = self.position
        if self.state != "OPERATION ENABLED":
            self._target = self.position
            self._homing = None
            return
        self._halted = bool(cw & c.CW_HALT)
        if self._halted:
            self._target = self.position
        if self.mode == c.MODE_PROFILE_POSITION:
            if rising & c.CW_NEW_SETPOINT and not self._halted:
                self._act_on_target(self._pending_target, relative=bool(cw & c.CW_RELATIVE))
            self._setpoint_ack = bool(cw & c.CW_NEW_SETPOINT)
        elif self.mode == c.MODE_HOMING and rising & c.CW_NEW_SETPOINT:
            if self._param(c.HOMING_METHOD, 0) in HOMING_METHODS:
                self._homing = time.monotonic() + self.homing_duration_s
                self._homing_status = 0
            else:
                self._homing_status = c.SW_FOLLOWING_ERROR  # homing error: method not modelled

    def quick_stop(self) -> None:
        """Quick stop (the controlword's, or the drive's reaction to a lost connection): an enabled
        drive stops where it is and stays in QUICK STOP ACTIVE; a switched-on one is switched off."""
        if self.state == "OPERATION ENABLED":
            self.state = "QUICK STOP ACTIVE"
            self._quick_stops += 1
        elif self.state in ("READY TO SWITCH ON", "SWITCHED ON"):
            self.state = "SWITCH ON DISABLED"
        self._target = self.position
        self._homing = None

    def disable_voltage(self) -> None:
        """Disable voltage (a reaction to a lost connection): the power stage goes off, FAULT stays."""
        if self.state != "FAULT":
            self.state = "SWITCH ON DISABLED"
        self._target = self.position
        self._homing = None

    def fault(self, code: int) -> None:
        """Go to FAULT with ``code`` in 0x603F, stopping where it is."""
        self.error_code = code
        self.state = "FAULT"
        self._target = self.position
        self._homing = None

    # ------------------------------------------------------------------------------ motion
    def move(self, now: float, dt: float) -> None:
        """One model step of ``dt`` [s] at monotonic time ``now``: homing, then following the target."""
        if self._homing is not None and now >= self._homing:
            self._homing = None
            self.position = self._target = float(self._param(c.HOME_OFFSET, 0))
            self._homing_status = c.SW_SETPOINT_ACK | c.SW_TARGET_REACHED
        if self.state != "OPERATION ENABLED" or self._halted:
            self.speed = 0.0
            return
        vmax = float(self._param(c.MAX_PROFILE_VELOCITY, 0))
        if self.mode == c.MODE_PROFILE_POSITION:
            vp = float(self._param(c.PROFILE_VELOCITY, 0))
            vmax = min(vp, vmax) if vp > 0 else vmax
        err = self._target - self.position
        step = min(abs(err), vmax * dt)
        self.position += math.copysign(step, err)
        self.speed = step / dt if dt > 0 else 0.0
        if step > 0 and dt > 0:
            self._max_speed = max(self._max_speed, min(self.speed, vmax))

    # ----------------------------------------------------------------------------- outputs
    def statusword(self) -> int:
        """The statusword (0x6041): the state's bits, remote, voltage enabled and the mode's bits."""
        sw = c.STATE_MASKS[self.state][1] | c.SW_REMOTE
        if self.state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE"):
            sw |= c.SW_VOLTAGE_ENABLED
        if self.mode == c.MODE_HOMING:
            sw |= self._homing_status
        else:
            if abs(self.position - self._target) < 0.5 or self._halted:
                sw |= c.SW_TARGET_REACHED
            if self.mode == c.MODE_PROFILE_POSITION and self._setpoint_ack:
                sw |= c.SW_SETPOINT_ACK
        return sw

    def stats(self) -> PeerStats:
        """What the model has seen (see :class:`PeerStats`)."""
        return PeerStats(
            self._n_targets, self._min_target, self._max_target, self._last_target, self._max_speed, self._quick_stops
        )

    def _act_on_target(self, value: int, relative: bool = False) -> None:
        self._n_targets += 1
        self._last_target = value
        self._min_target = value if self._min_target is None else min(self._min_target, value)
        self._max_target = value if self._max_target is None else max(self._max_target, value)
        goal = (self._target + value) if relative else float(value)
        lo, hi = self._param(c.SOFTWARE_POSITION_LIMIT, 1), self._param(c.SOFTWARE_POSITION_LIMIT, 2)
        if not self._halted:
            self._target = min(max(goal, lo), hi)
