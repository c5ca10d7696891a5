"""Recovery off the loop, in the real control process: while a slow reset (a reconnect) runs, the
loop publishes every period, the other requests are answered at once (the heavy requests have
their own pipe and thread), and enabling is refused until the reset is done."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from functools import partial

import pytest

from tests.safety.drivers import robot_with_signals
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess

A = "holder"
SLOW_RESET_S = 0.8
RATE = 250.0


@pytest.fixture
def proc() -> Iterator[ControlProcess]:
    q0 = docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()
    p = ControlProcess(rate_hz=RATE, robot=partial(robot_with_signals, q0, reset_delay_s=SLOW_RESET_S))
    p.start()
    yield p
    p.stop()


def test_requests_are_answered_and_enable_refused_while_a_slow_reset_runs(proc: ControlProcess) -> None:
    assert proc.pid is not None
    proc.take_control(A)
    os.kill(proc.pid, signal.SIGWINCH)  # the cable link faults: its reset takes SLOW_RESET_S
    wait_until(lambda: "no status" in proc.snapshot().fault, 5, "the cable fault")
    before = proc.snapshot().seq
    done: list[BaseException | None] = []
    t = threading.Thread(target=lambda: done.append(proc.reset_estop(A)), daemon=True)
    t.start()
    wait_until(lambda: proc.snapshot().seq > before + 5, 2, "a few periods")
    assert t.is_alive()  # the reset still runs
    c0 = time.monotonic()
    proc.heartbeat(A)
    answered = time.monotonic() - c0
    with pytest.raises(ServiceError, match="a reset is running"):
        proc.enable(A)
    t.join(5)
    assert done == [None]
    print(f"\na heartbeat answered in {answered * 1e3:.1f} ms during a {SLOW_RESET_S:g} s reset")
    assert answered < SLOW_RESET_S / 4  # not queued behind the reset
    seen = proc.snapshots_since(before)
    assert [s.seq for s in seen] == list(range(before + 1, before + 1 + len(seen)))  # every period published
    assert len(seen) >= SLOW_RESET_S * RATE * 0.8
    wait_until(lambda: not proc.snapshot().fault, 2, "the cable back")
    proc.enable(A)
