"""The deadman in the loop itself: while enabled, a holder silent for longer than ``DEADMAN_S`` gets
motion disabled by ``tick`` (the clock is injected, so the deadline is exact); commands and
heartbeats of the holder count, reads and other clients do not; a running path stops with it."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.core.state import Mode, Snapshot
from workstation.service.control_service import ControlService
from workstation.service.errors import NotHolderError
from workstation.service.lease import DEADMAN_S

A = "client 1"
B = "rest#2"


class Clock:
    """A clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def run() -> tuple[ControlService, Clock]:
    clock = Clock()
    svc = ControlService(rate_hz=125.0, clock=clock)
    svc.take_control(A)
    svc.enable(A)
    return svc, clock


def _side(svc: ControlService, d_m: float) -> np.ndarray:
    snap = svc.snapshot()
    side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
    return np.asarray(snap.model_tip_m) + d_m * side / np.linalg.norm(side)


def _tick(svc: ControlService, clock: Clock, dt_s: float) -> Snapshot:
    clock.t += dt_s
    return svc.tick()


def test_a_silent_holder_loses_motion_after_the_deadline_not_before(run: tuple[ControlService, Clock]) -> None:
    svc, clock = run
    svc.set_target(A, _side(svc, 0.003))
    snap = _tick(svc, clock, DEADMAN_S - 0.01)
    assert snap.enabled and snap.mode == Mode.TRACKING.value
    assert snap.heartbeat_age_s == pytest.approx(DEADMAN_S - 0.01)
    snap = _tick(svc, clock, 0.02)
    assert not snap.enabled and snap.mode == Mode.DISABLED.value
    assert snap.stop_reason.startswith(f"deadman: no command or heartbeat from {A}")
    q = np.array(svc.snapshot().q)
    commands = svc.robot_io.commands
    for _ in range(5):
        _tick(svc, clock, 0.008)
    assert svc.robot_io.commands == commands  # nothing commanded after the trip
    np.testing.assert_array_equal(svc.snapshot().q, q)
    assert svc.holder == A  # the lease outlives the deadman; enabling again is the holder's choice
    svc.enable(A)
    snap = _tick(svc, clock, 0.008)
    assert snap.enabled and snap.stop_reason == ""


def test_heartbeats_and_commands_keep_it_alive_reads_and_others_do_not(run: tuple[ControlService, Clock]) -> None:
    svc, clock = run
    for _ in range(10):  # 2 s of heartbeats every 0.2 s
        svc.heartbeat(A)
        assert _tick(svc, clock, 0.2).enabled
    for k in range(5):  # commands count as heartbeats
        svc.set_target(A, _side(svc, 0.001 * (k % 2)))
        assert _tick(svc, clock, 0.3).enabled
    with pytest.raises(NotHolderError):
        svc.heartbeat(B)  # another client's heartbeat is refused ...
    svc.snapshot()
    svc.snapshots_since(0)  # ... and reads are nobody's heartbeat
    assert _tick(svc, clock, 0.15).enabled  # 0.45 s since the last command
    assert not _tick(svc, clock, 0.1).enabled  # 0.55 s


def test_a_path_runs_only_while_the_deadman_lives(run: tuple[ControlService, Clock]) -> None:
    svc, clock = run
    a, b = _side(svc, 0.001), _side(svc, 0.004)
    pid = svc.run_path(A, [a.tolist(), b.tolist()], 0.002)
    for _ in range(40):
        svc.heartbeat(A)
        assert _tick(svc, clock, 0.008).mode == Mode.PATH.value
    clock.t += DEADMAN_S + 0.001
    snap = svc.tick()
    assert not snap.enabled and snap.path_id == 0
    outcome = svc.path_outcome(pid)
    assert outcome is not None and outcome[0] == "stopped" and outcome[1] < 1.0
    svc.enable(A)
    assert _tick(svc, clock, 0.008).mode != Mode.PATH.value  # not resumed


def test_without_a_holder_there_is_nothing_to_judge() -> None:
    clock = Clock()
    svc = ControlService(rate_hz=125.0, clock=clock)
    clock.t += 10.0
    snap = svc.tick()
    assert snap.heartbeat_age_s == 0.0 and snap.holder is None and snap.stop_reason == ""


def test_a_beat_past_the_request_path_counts_only_for_the_holder_that_sent_it() -> None:
    """``add_beat_source``: the latest beat's time (shared memory in the control process) keeps the
    holder's motion alive; a beat older than the holder's ``take`` (a former holder's) does not."""
    clock = Clock()
    latest = [0.0]
    svc = ControlService(rate_hz=125.0, clock=clock)
    svc.add_beat_source(lambda: latest[0])
    svc.take_control(A)
    svc.enable(A)
    for _ in range(4):  # 1.2 s of beats every 0.3 s, no command: motion stays
        clock.t += 0.3
        latest[0] = clock.t - 0.01
        assert svc.tick().enabled
    svc.release_control(A)
    latest[0] = clock.t  # A's last beat, sent before B takes the lease
    clock.t += 0.01
    svc.take_control(B)
    svc.enable(B)
    snap = _tick(svc, clock, DEADMAN_S + 0.01)  # only A's old beat: B is silent
    assert not snap.enabled and snap.stop_reason.startswith(f"deadman: no command or heartbeat from {B}")
