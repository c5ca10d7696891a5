"""Simulated drivers: an ideal position-servo UR5 and cable motor (the default, no hardware).

Each reaches the commanded position at once (before the next ``state()``), as in the headless
simulation. They implement ``ArmDriver`` / ``CableDriver`` like the network drivers, including
link states, so the control service treats simulation and hardware alike, and latch the e-stop
as the hardware does (``latch_estop``: a protective stop, a quick stop). ``inject_fault`` is
for tests of the service's fault handling.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np

from workstation.core import FloatArray
from workstation.hardware.base import ArmState, CableState, LinkState


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


class SimArm:
    """Ideal UR5 servo. Args: q0_rad: start joints [rad], shape (6,)."""

    def __init__(self, q0_rad: FloatArray) -> None:
        q = np.asarray(q0_rad, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q0_rad must be 6 finite numbers, got {q0_rad}")
        self._lock = threading.Lock()
        self._state = ArmState(_frozen(q), time.monotonic(), LinkState.DISCONNECTED)
        self.commands = 0

    def connect(self) -> None:
        with self._lock:
            self._state = ArmState(self._state.q_rad, time.monotonic(), LinkState.READY)

    def state(self) -> ArmState:
        with self._lock:
            st = self._state
        # the simulated link is always fresh while connected
        return ArmState(st.q_rad, time.monotonic(), st.link, st.fault, st.robot_mode, st.safety_mode)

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

    def move_to(self, q_rad: FloatArray) -> None:
        """Place the simulated arm (re-docking in simulation): no motion model, it is there."""
        with self._lock:
            self._state = replace(self._state, q_rad=_frozen(np.asarray(q_rad, dtype=float)), stamp_s=time.monotonic())

    def hold(self) -> None:
        with self._lock:
            if self._state.link is LinkState.MOVING:
                self._state = replace(self._state, stamp_s=time.monotonic(), link=LinkState.READY)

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
    """Ideal cable motor. Args: position_m: start cable displacement [m]; max_m: range [m]."""

    def __init__(self, position_m: float = 0.0, max_m: float = 0.009) -> None:
        if not (math.isfinite(position_m) and 0.0 <= position_m <= max_m):
            raise ValueError(f"position_m must be in [0, {max_m}] m, got {position_m}")
        self.max_m = max_m
        self._lock = threading.Lock()
        self._state = CableState(float(position_m), time.monotonic(), LinkState.DISCONNECTED)
        self.commands = 0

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
