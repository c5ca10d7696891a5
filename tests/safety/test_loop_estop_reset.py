"""An e-stop pressed during a reset is never undone (a generation counter): the latch stays up while
a slow reset (a reconnect) runs, and a press meanwhile — a call, or only the shared-memory flag —
makes the reset refuse. In the service and in the real control process."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from functools import partial

import pytest

from tests.safety.drivers import faulty_robot, robot_with_signals
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.core.state import Mode
from workstation.service.control_service import ControlService
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess

A = "holder"
SLOW_RESET_S = 0.8


@pytest.fixture(scope="module")
def q0() -> list[float]:
    return docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()


def _in_thread(fn: Callable[[], None]) -> tuple[threading.Thread, list[BaseException | None]]:
    """Run ``fn`` on a thread; the list gets its exception (or None)."""
    out: list[BaseException | None] = []

    def run() -> None:
        try:
            fn()
            out.append(None)
        except BaseException as exc:
            out.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, out


class Flag:
    """A one-shot e-stop request, like the shared-memory flag."""

    def __init__(self) -> None:
        self.up = False

    def take(self) -> bool:
        up, self.up = self.up, False
        return up


@pytest.fixture
def latched(q0: list[float]) -> tuple[ControlService, Flag]:
    """A service with the e-stop latched and a lost cable link whose reset takes ``SLOW_RESET_S``."""
    robot, _arm, cable = faulty_robot(q0)
    cable.reset_delay_s = SLOW_RESET_S
    svc = ControlService(rate_hz=125.0, robot_io=robot)
    flag = Flag()
    svc.add_estop_source(flag.take)
    svc.take_control(A)
    svc.estop(A)
    cable.inject_fault("no status for 0.5 s")
    assert svc.tick().mode == Mode.ESTOP.value
    return svc, flag


@pytest.mark.parametrize("press", ["call", "flag taken by the loop", "flag still pending"])
def test_an_estop_pressed_during_a_slow_reset_stays_latched(latched: tuple[ControlService, Flag], press: str) -> None:
    svc, flag = latched
    t, out = _in_thread(partial(svc.reset_estop, A))
    time.sleep(SLOW_RESET_S / 3)
    assert t.is_alive()  # the reconnect is still running
    assert svc.tick().estop  # the latch stays up during it
    if press == "call":
        svc.estop("viewer")
    else:
        flag.up = True
        if press == "flag taken by the loop":
            svc.tick()
    t.join(5)
    assert isinstance(out[0], ServiceError) and "pressed during the reset" in str(out[0]), out
    for _ in range(3):
        snap = svc.tick()
        assert snap.estop and snap.mode == Mode.ESTOP.value
    with pytest.raises(ServiceError, match="e-stop is latched"):
        svc.enable(A)
    svc.reset_estop(A)  # nobody presses this time (the link is back: quick)
    assert not svc.tick().estop
    svc.enable(A)


def test_a_reset_without_a_press_clears_the_latch(latched: tuple[ControlService, Flag]) -> None:
    svc, _flag = latched
    t0 = time.monotonic()
    svc.reset_estop(A)
    assert time.monotonic() - t0 >= SLOW_RESET_S  # it did reconnect
    snap = svc.tick()
    assert not snap.estop and snap.fault == "" and snap.mode == Mode.DISABLED.value


@pytest.fixture
def slow_reset_process(q0: list[float]) -> Iterator[ControlProcess]:
    p = ControlProcess(rate_hz=250.0, robot=partial(robot_with_signals, q0, reset_delay_s=SLOW_RESET_S))
    p.start()
    yield p
    p.stop()


def test_in_the_control_process_a_flag_raised_during_a_slow_reset_is_never_undone(
    slow_reset_process: ControlProcess,
) -> None:
    proc = slow_reset_process
    assert proc.pid is not None
    proc.take_control(A)
    proc.estop(A)
    os.kill(proc.pid, signal.SIGWINCH)  # the cable link faults: the reset reconnects (slowly)
    wait_until(lambda: "no status" in proc.snapshot().fault, 5, "the cable fault")
    t, out = _in_thread(partial(proc.reset_estop, A))
    time.sleep(SLOW_RESET_S / 3)
    assert t.is_alive()
    pressed = proc.snapshot()
    assert pressed.estop  # latched throughout the reset
    proc._ring.request_estop()  # a press while the pipe is busy: the flag acts, the call would wait
    t.join(5)
    assert isinstance(out[0], ServiceError) and "pressed during the reset" in str(out[0]), out
    time.sleep(0.2)
    after = proc.snapshots_since(pressed.seq)
    assert len(after) > 20 and all(s.estop and not s.enabled for s in after)
    proc.reset_estop(A)
    wait_until(lambda: not proc.snapshot().estop, 2, "the second reset")
