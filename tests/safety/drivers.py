"""Simulated drivers that fail on demand, for the safety tests of the loop (in-process and in
the real control process, built there by ``robot``).

``FaultyArm`` / ``FaultyCable`` are the simulation's drivers plus counters (``holds``, the
commands the simulation already counts) and injections: ``fail(method, exc)`` makes the next
calls of ``state``/``command``/``hold``/``reset`` raise ``exc``; ``FaultyCable.reading_m``
replaces the measured cable position (an encoder count off the range, NaN); ``reset_delay_s``
makes a reset as slow as a reconnect.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from workstation.core import FloatArray
from workstation.hardware import HardwareConfig
from workstation.hardware.base import ArmState, CableState
from workstation.hardware.robot_io import RobotIO
from workstation.hardware.sim import SimArm, SimCable
from workstation.kinematics import RobotModel, load_default


class _Faults:
    """Per-method injections: ``fail("state", exc, times=n)`` raises ``exc`` on the next ``n`` calls."""

    def __init__(self) -> None:
        self._fail: dict[str, tuple[BaseException, int]] = {}
        self.holds = 0
        self.reset_delay_s = 0.0

    def fail(self, method: str, exc: BaseException, times: int = 1_000_000) -> None:
        self._fail[method] = (exc, times)

    def heal(self) -> None:
        self._fail.clear()

    def _maybe_raise(self, method: str) -> None:
        got = self._fail.get(method)
        if got is None:
            return
        exc, times = got
        if times <= 1:
            del self._fail[method]
        else:
            self._fail[method] = (exc, times - 1)
        raise exc


class FaultyArm(SimArm, _Faults):
    def __init__(self, q0_rad: Sequence[float]) -> None:
        SimArm.__init__(self, np.asarray(q0_rad, dtype=float))
        _Faults.__init__(self)

    def state(self) -> ArmState:
        self._maybe_raise("state")
        return SimArm.state(self)

    def command(self, q_rad: FloatArray) -> None:
        self._maybe_raise("command")
        SimArm.command(self, q_rad)

    def hold(self) -> None:
        self.holds += 1
        self._maybe_raise("hold")
        SimArm.hold(self)

    def reset(self) -> None:
        time.sleep(self.reset_delay_s)
        SimArm.reset(self)


class FaultyCable(SimCable, _Faults):
    def __init__(self, position_m: float) -> None:
        SimCable.__init__(self, position_m)
        _Faults.__init__(self)
        self.reading_m: float | None = None  # the measured position reported instead of the true one

    def state(self) -> CableState:
        self._maybe_raise("state")
        st = SimCable.state(self)
        if self.reading_m is None:
            return st
        return CableState(self.reading_m, st.stamp_s, st.link, st.fault)

    def command(self, position_m: float) -> None:
        self._maybe_raise("command")
        SimCable.command(self, position_m)

    def hold(self) -> None:
        self.holds += 1
        self._maybe_raise("hold")
        SimCable.hold(self)

    def reset(self) -> None:
        time.sleep(self.reset_delay_s)
        SimCable.reset(self)


def faulty_robot(q0: Sequence[float]) -> tuple[RobotIO, FaultyArm, FaultyCable]:
    """A connected simulated robot at ``q0`` (shape (7,)) with injectable drivers."""
    arm, cable = FaultyArm(q0[:6]), FaultyCable(float(q0[6]))
    robot = RobotIO(arm, cable, RobotModel(load_default()))
    robot.connect()
    return robot, arm, cable


#: What the drivers built by ``robot_with_signals`` do on a signal (in the control process).
PLANT_ERROR = "q_sdm_m must be finite and within [0, 0.009] m, got -2.03e-08"


def hardware_robot_with_injections(cfg: HardwareConfig, spec: str) -> RobotIO:
    """For ``ControlProcess(robot=partial(hardware_robot_with_injections, cfg, spec))``: the real
    hardware drivers (ur_rtde, CANopen), whose cable readings change on SIGUSR1 to what the file
    ``spec`` says (JSON): ``"raise"`` (the reading raises ``ValueError(PLANT_ERROR)``), a number
    (the measured cable position reported instead [m]; NaN allowed) or ``null`` (the real one).
    The first reading so changed writes its time [s, wall clock] to ``spec + ".seen"``."""
    from workstation.service.loop_process import _hardware_robot

    robot = _hardware_robot(cfg)
    real_state = robot.cable.state
    box: dict[str, object] = {}

    def state() -> CableState:
        st = real_state()
        inj = box.get("cable")
        if inj is None:
            return st
        if not box.get("seen"):
            box["seen"] = True
            Path(spec + ".seen").write_text(repr(time.time()))
        if inj == "raise":
            raise ValueError(PLANT_ERROR)
        return CableState(float(inj), st.stamp_s, st.link, st.fault)  # type: ignore[arg-type]

    def load(*_: object) -> None:
        box["cable"], box["seen"] = json.loads(Path(spec).read_text()), False

    setattr(robot.cable, "state", state)  # noqa: B010 (an instance attribute in front of the method)
    signal.signal(signal.SIGUSR1, load)
    return robot


def robot_with_signals(q0: Sequence[float], reset_delay_s: float = 0.0) -> RobotIO:
    """For ``ControlProcess(robot=partial(robot_with_signals, q0))``, called in the child.

    SIGUSR1: the cable's readings raise ``ValueError(PLANT_ERROR)`` (what the plant raised for
    one encoder count below 0 before ``RobotIO`` clamped); SIGUSR2: they raise ``SystemExit``
    (not an ``Exception``: the loop thread ends); SIGWINCH: the cable link goes to FAULT (its
    reset then takes ``reset_delay_s``)."""
    robot, arm, cable = faulty_robot(q0)
    arm.reset_delay_s = cable.reset_delay_s = reset_delay_s
    signal.signal(signal.SIGUSR1, lambda *_: cable.fail("state", ValueError(PLANT_ERROR)))
    signal.signal(signal.SIGUSR2, lambda *_: cable.fail("state", SystemExit("injected")))
    signal.signal(signal.SIGWINCH, lambda *_: cable.inject_fault("no status for 0.5 s"))
    return robot
