"""Pipe calls carry request ids: a reply is matched to its call, a timed-out call's late reply is
dropped (before, every reply after a timeout belonged to the previous call)."""

from __future__ import annotations

import os
import signal
from functools import partial

import pytest

from tests.safety.drivers import robot_with_signals
from tests.support.wait import wait_until
from workstation.control import ControllerSettings
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess

A = "holder"


def test_a_late_reply_is_dropped_and_each_reply_matches_its_call() -> None:
    q0 = docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()
    proc = ControlProcess(rate_hz=125.0, robot=partial(robot_with_signals, q0, reset_delay_s=1.0))
    proc.start()
    try:
        assert proc.pid is not None
        proc.take_control(A)
        os.kill(proc.pid, signal.SIGWINCH)  # a lost cable link: the reset reconnects for 1 s
        wait_until(lambda: proc.snapshot().fault != "", 5, "the cable fault")
        proc.call_timeout_s = 0.2
        with pytest.raises(ServiceError, match="did not answer reset_estop within 0.2 s"):
            proc.reset_estop(A)
        proc.call_timeout_s = 10.0
        settings = proc.update_settings(A, tip_speed_max_m_s=0.01)  # sent while the reset still runs
        assert isinstance(settings, ControllerSettings) and settings.tip_speed_max_m_s == 0.01
        assert proc.path_outcome(12345) is None
        tip = proc.snapshot().model_tip_m
        assert proc.run_path(A, [tip, tip + [0.0, 0.0, 0.001]], 0.005) == 1
        assert proc.run_path(A, [tip, tip + [0.0, 0.001, 0.0]], 0.005) == 2
        assert proc.path_outcome(1) == ("stopped", 0.0)
        assert proc.holder == A
    finally:
        proc.stop()
