"""The control service without a browser: enable gating, e-stop latch, lease, rate limiting, hold, redock.

Most tests drive ``tick()`` directly (deterministic, no thread); one runs the real loop thread.
Docking is cached per process, so only the first service (and the first re-dock) pays the IK.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from workstation.control.qp import QpStatus
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.core.state import Mode
from workstation.service.control_service import ControlService
from workstation.service.errors import NotHolderError, ServiceError

A = "browser-1"
B = "browser-2"


@pytest.fixture
def svc() -> ControlService:
    # Ticks driven by hand run slower than real time: no deadman here (tests/safety has its tests).
    return ControlService(rate_hz=125.0, deadman_s=None)


def _offset_target(s: ControlService, dx_m: float = 0.003) -> np.ndarray:
    """A reachable target ``dx_m`` from the current tip, perpendicular to the shaft."""
    snap = s.snapshot()
    axis = np.asarray(snap.entry_axis)
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    return np.asarray(snap.model_tip_m) + dx_m * side


def test_nothing_moves_until_enabled(svc: ControlService) -> None:
    q0 = np.array(svc.snapshot().q)
    svc.take_control(A)
    svc.set_target(A, _offset_target(svc))
    for _ in range(20):
        snap = svc.tick()
    assert snap.mode == Mode.DISABLED.value and not snap.enabled
    assert svc.robot_io.commands == 0
    np.testing.assert_array_equal(snap.q, q0)
    svc.enable(A)
    for _ in range(20):
        snap = svc.tick()
    assert snap.enabled and svc.robot_io.commands == 20
    assert np.linalg.norm(np.asarray(snap.q) - q0) > 1e-4


def test_enable_requires_the_lease(svc: ControlService) -> None:
    with pytest.raises(NotHolderError, match="take control"):
        svc.enable(A)
    svc.take_control(A)
    with pytest.raises(NotHolderError, match=f"held by {A}"):
        svc.enable(B)


def test_estop_stops_at_once_and_latches(svc: ControlService) -> None:
    svc.take_control(A)
    svc.enable(A)
    svc.set_target(A, _offset_target(svc, 0.004))
    for _ in range(10):
        svc.tick()
    moving_q = np.array(svc.snapshot().q)
    commands = svc.robot_io.commands
    svc.estop(B)  # anyone may press it, also a client without the lease
    for _ in range(30):
        snap = svc.tick()
    assert svc.robot_io.commands == commands
    np.testing.assert_array_equal(snap.q, moving_q)
    assert snap.estop and snap.mode == Mode.ESTOP.value and not snap.enabled
    assert svc.estop_by == B
    with pytest.raises(ServiceError, match="e-stop is latched"):
        svc.enable(A)
    with pytest.raises(NotHolderError):
        svc.reset_estop(B)
    svc.reset_estop(A)
    snap = svc.tick()
    assert not snap.estop and snap.mode == Mode.DISABLED.value  # still disabled after the reset
    assert svc.robot_io.commands == commands
    svc.enable(A)
    assert svc.tick().enabled


def test_lease_rules(svc: ControlService) -> None:
    svc.take_control(A)
    svc.take_control(A)  # idempotent for the holder
    with pytest.raises(NotHolderError):
        svc.take_control(B)
    for call in (
        lambda: svc.set_target(B, [0.4, 0.1, 0.05]),
        lambda: svc.run_path(B, [[0.4, 0.1, 0.05], [0.41, 0.1, 0.05]]),
        lambda: svc.stop_path(B),
        lambda: svc.redock(B, 1),
        lambda: svc.release_control(B),
        lambda: svc.update_settings(B, eps_m=0.0008),
    ):
        with pytest.raises(NotHolderError):
            call()
    assert svc.tick().holder == A
    svc.enable(A)
    svc.release_control(A)
    snap = svc.tick()
    assert snap.holder is None and not snap.enabled
    svc.take_control(B)
    svc.enable(B)
    svc.client_disconnected(A)  # not the holder: no effect
    assert svc.tick().enabled
    svc.client_disconnected(B)  # the holder leaves: control released, motion stops
    snap = svc.tick()
    assert snap.holder is None and not snap.enabled and snap.mode == Mode.DISABLED.value


def test_reference_is_rate_limited_by_tip_speed(svc: ControlService) -> None:
    # The reference moves at the reference limit: 90 % of the tip speed limit (catch-up headroom).
    v = svc.settings.reference_speed_max_m_s
    assert v == pytest.approx(0.9 * svc.settings.tip_speed_max_m_s)
    dt = svc.period_s
    target = _offset_target(svc, 0.005)
    svc.take_control(A)
    svc.enable(A)
    svc.set_target(A, target)
    prev = np.asarray(svc.snapshot().reference_m)
    steps = []
    for _ in range(60):
        snap = svc.tick()
        ref = np.asarray(snap.reference_m)
        steps.append(float(np.linalg.norm(ref - prev)))
        prev = ref
    steps_arr = np.array(steps)
    assert steps_arr.max() <= v * dt + 1e-12
    # 5 mm at 18 mm/s and 125 Hz: 34.7 full steps, then the reference sits on the target.
    n_full = int(0.005 / (v * dt))
    np.testing.assert_allclose(steps_arr[: n_full - 1], v * dt, rtol=1e-9)
    np.testing.assert_allclose(snap.reference_m, target, atol=1e-12)
    for _ in range(100):
        snap = svc.tick()
    assert snap.mode == Mode.IDLE.value
    assert np.linalg.norm(np.asarray(snap.model_tip_m) - target) < 1e-5
    assert snap.tip_error_m < 5e-4  # the plant tip, which the controller does not know
    assert snap.rcm_distance_m <= snap.eps_m


def test_failed_solve_holds(svc: ControlService) -> None:
    svc.take_control(A)
    svc.enable(A)
    svc.set_target(A, _offset_target(svc))
    for _ in range(5):
        svc.tick()
    real_step = svc.controller.step

    def failing(q: np.ndarray, target: np.ndarray, dt: float):  # type: ignore[no-untyped-def]
        return real_step(q, target, dt)._replace(status=QpStatus.INFEASIBLE, message="injected", q_next=q + 0.1)

    svc.controller.step = failing  # type: ignore[method-assign]
    before = svc.snapshot()
    commands = svc.robot_io.commands
    for _ in range(10):
        snap = svc.tick()
        np.testing.assert_array_equal(snap.q, before.q)  # every period: the same q, never a jump
    assert svc.robot_io.commands == commands + 10  # holding re-sends the last commanded q (servo stream alive)
    np.testing.assert_array_equal(snap.reference_m, before.reference_m)  # the reference waits too
    assert snap.mode == Mode.HOLD.value and snap.status == "infeasible" and snap.message == "injected"
    assert snap.held_steps == 10
    svc.controller.step = real_step  # type: ignore[method-assign]
    assert svc.tick().status == "solved"
    assert svc.robot_io.commands == commands + 11


def test_redock_only_when_disabled(svc: ControlService) -> None:
    holes = DEFAULT_ANATOMY.holes()
    svc.take_control(A)
    svc.enable(A)
    with pytest.raises(ServiceError, match="disable motion"):
        svc.redock(A, 1)
    with pytest.raises(ServiceError, match="hole index"):
        svc.redock(A, 7)
    svc.disable(A)
    svc.redock(A, 1)
    snap = svc.tick()
    assert snap.hole_index == 1
    np.testing.assert_allclose(snap.rcm_m, holes[1].point_m)
    assert snap.rcm_distance_m < 1e-6
    # the new entry is live in the controller: the tip follows a target with the RCM in hole 2
    svc.enable(A)
    target = _offset_target(svc, 0.003)
    svc.set_target(A, target)
    for _ in range(80):
        snap = svc.tick()
    assert np.linalg.norm(np.asarray(snap.model_tip_m) - target) < 1e-4
    assert snap.rcm_distance_m <= snap.eps_m


def test_run_path_approaches_then_follows(svc: ControlService) -> None:
    start = _offset_target(svc, 0.002)
    end = _offset_target(svc, -0.002)
    svc.take_control(A)
    svc.enable(A)
    svc.run_path(A, [start, end], speed_m_s=0.01)
    progress = []
    for _ in range(200):
        snap = svc.tick()
        progress.append(snap.path_progress)
        if snap.mode != Mode.PATH.value:
            break
    assert snap.mode == Mode.IDLE.value
    assert np.all(np.diff(progress[:-1]) >= 0) and max(progress) == pytest.approx(1.0)
    # 2 mm approach + 4 mm path at 10 mm/s: ≈ 0.6 s = 75 periods
    assert 70 <= len(progress) <= 80
    np.testing.assert_allclose(snap.reference_m, end, atol=1e-12)


def test_paths_have_ids_and_outcomes(svc: ControlService) -> None:
    start = _offset_target(svc, 0.001)
    end = _offset_target(svc, -0.001)
    svc.take_control(A)
    svc.enable(A)
    first = svc.run_path(A, [start, end], speed_m_s=0.01)
    snap = svc.tick()
    assert snap.path_id == first and svc.path_outcome(first) is None
    second = svc.run_path(A, [start, end], speed_m_s=0.01)  # replaces the first
    assert second == first + 1
    outcome = svc.path_outcome(first)
    assert outcome is not None and outcome[0] == "stopped"
    for _ in range(100):
        snap = svc.tick()
        if snap.mode != Mode.PATH.value:
            break
    assert snap.path_id == 0 and svc.path_outcome(second) == ("done", 1.0)
    third = svc.run_path(A, [start, end], speed_m_s=0.01)
    svc.tick()
    svc.stop_path(A)
    outcome = svc.path_outcome(third)
    assert outcome is not None and outcome[0] == "stopped" and 0.0 <= outcome[1] < 1.0


def test_settings_change_is_swapped_in_by_the_loop(svc: ControlService) -> None:
    svc.take_control(A)
    with pytest.raises(ServiceError, match="eps_m"):
        svc.update_settings(A, eps_m=1.0)
    new = svc.update_settings(A, eps_m=0.0008, polygon_sides=8, tip_speed_max_m_s=0.01)
    assert new.eps_m == 0.0008
    snap = svc.tick()
    assert snap.eps_m == 0.0008 and snap.tip_speed_m_s == 0.01
    assert svc.controller.settings.polygon_sides == 8


def test_loop_thread_runs_at_the_rate() -> None:
    svc = ControlService(rate_hz=250.0)
    svc.start()
    try:
        time.sleep(0.6)
        snap = svc.snapshot()
    finally:
        svc.stop()
    assert not svc.running
    # A sanity check, not a timing target (that is benchmarks/loop_jitter.py): the thread runs,
    # about at its rate and never faster, also on a loaded machine.
    expected = 0.6 * 250
    assert 0.4 * expected <= snap.seq <= 1.1 * expected
    assert snap.period_mean_s >= 0.95 / 250
    seq = svc.snapshot().seq
    time.sleep(0.05)
    assert svc.snapshot().seq == seq  # stopped


def test_rejects_bad_requests(svc: ControlService) -> None:
    svc.take_control(A)
    with pytest.raises(ServiceError, match="finite"):
        svc.set_target(A, [0.0, float("nan"), 0.0])
    with pytest.raises(ServiceError, match="speed"):
        svc.run_path(A, [[0.4, 0.1, 0.05]], speed_m_s=-1.0)
    with pytest.raises(ServiceError, match="rate"):
        ControlService(rate_hz=0.0)


def test_snapshots_since_returns_every_period_in_order(svc: ControlService) -> None:
    start = svc.snapshot().seq
    for _ in range(5):
        svc.tick()
    got = svc.snapshots_since(start)
    assert [s.seq for s in got] == list(range(start + 1, start + 6))
    assert svc.snapshots_since(got[-1].seq) == []
    assert [s.seq for s in svc.snapshots_since(got[1].seq)] == [s.seq for s in got[2:]]
