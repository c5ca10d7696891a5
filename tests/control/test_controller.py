"""``Controller.step`` on the seed entry: constraints hold on the true kinematics, failures hold still."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.control.constraints import Rows, StepContext
from workstation.control.controller import Controller, ControllerError, ControllerSettings
from workstation.control.qp import PiqpSolver, QpStatus

DT = 1 / 125
SLACK = 1e-9


def _ctrl(seed, compiled: bool | None = None, **overrides) -> Controller:
    return Controller(seed.robot, seed.r, seed.n, replace(seed.settings, **overrides), compiled=compiled)


def _check_step(seed, ctrl: Controller, q: np.ndarray, res, dt: float) -> None:
    """The invariants every solved step keeps, on the nonlinear kinematics."""
    s = ctrl.settings
    assert res.status is QpStatus.SOLVED, res.message
    assert np.array_equal(res.dq, res.q_next - q)
    before = seed.robot.evaluate(q)
    after = seed.robot.evaluate(res.q_next)
    assert seed.robot.closest_point(after, seed.r).distance_m <= s.eps_m
    assert -SLACK <= res.q_next[6] <= 0.009 + SLACK
    speed = np.append(s.joint_speed_max_rad_s, s.cable_speed_max_m_s)
    assert np.all(np.abs(res.dq) <= speed * dt + SLACK), np.abs(res.dq) / (speed * dt)
    v_dt = s.tip_speed_max_m_s * dt
    # The rows bound the linearized tip motion exactly; the true motion within 1 % of it.
    assert np.linalg.norm(before.J_tip @ res.dq) <= v_dt + SLACK
    assert np.linalg.norm(after.p_tip - before.p_tip) <= 1.01 * v_dt + SLACK


vec3 = st.tuples(*(st.floats(-5e-3, 5e-3) for _ in range(3))).map(np.array)


@settings(max_examples=60, deadline=None)
@given(
    cable=st.one_of(st.just(0.0), st.just(0.009), st.floats(0.0, 0.009)),
    warmup_target=vec3,
    warmup_steps=st.integers(0, 25),
    target=vec3,
    dt=st.sampled_from([DT, 0.002, 0.02]),
    compiled=st.booleans(),
)
def test_step_keeps_rcm_cable_and_speed_limits(seed, cable, warmup_target, warmup_steps, target, dt, compiled) -> None:
    """On both paths (the compiled kernel and the NumPy one)."""
    ctrl = _ctrl(seed, compiled)
    q = seed.q
    q[6] = cable
    tip0 = seed.robot.evaluate(q).p_tip
    # Drive to a generic state first (RCM slightly off centre, cable moving), checking every step.
    for _ in range(warmup_steps):
        res = ctrl.step(q, tip0 + warmup_target, dt)
        _check_step(seed, ctrl, q, res, dt)
        q = res.q_next
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + target, dt)
    _check_step(seed, ctrl, q, res, dt)


def test_true_tip_displacement_within_tip_speed_budget(seed) -> None:
    ctrl = _ctrl(seed)
    q = seed.q
    tip = seed.robot.evaluate(q).p_tip
    res = ctrl.step(q, tip + 5e-3 * np.array([1.0, -1.0, 1.0]), DT)
    assert res.ok
    moved = np.linalg.norm(seed.robot.evaluate(res.q_next).p_tip - tip)
    assert moved <= ctrl.settings.tip_speed_max_m_s * DT + SLACK


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("cable", [0.0, 0.003, 0.0089])
@pytest.mark.parametrize("offset", [(5e-5, 0, 0), (0, -5e-5, 0), (0, 0, 5e-5), (3e-5, 3e-5, -3e-5)])
def test_reachable_target_is_reached_in_one_step(seed, cable: float, offset, compiled: bool) -> None:
    # Pure tracking: without the secondary tasks (posture, RCM centering), which trade µm of tip
    # error for posture and move in the null space while the tip holds.
    ctrl = _ctrl(seed, compiled, posture_weight=0.0, rcm_centering_weight=0.0)
    q = seed.q
    q[6] = cable
    target = seed.robot.evaluate(q).p_tip + np.array(offset)
    res = ctrl.step(q, target, DT)
    _check_step(seed, ctrl, q, res, DT)
    assert np.linalg.norm(seed.robot.evaluate(res.q_next).p_tip - target) < 1e-6
    # Already there: the next step hardly moves.
    res2 = ctrl.step(res.q_next, target, DT)
    assert res2.ok and np.linalg.norm(res2.dq) < 1e-4


def test_posture_task_moves_only_in_the_null_space(seed) -> None:
    """With the tip on target, the posture task pulls the cable toward its preferred value while
    the tip stays within a few µm, at most at the posture speed cap."""
    ctrl = _ctrl(seed)
    q = seed.q.copy()
    q[6] = 0.0
    target = seed.robot.evaluate(q).p_tip
    for _ in range(50):
        res = ctrl.step(q, target, DT)
        _check_step(seed, ctrl, q, res, DT)
        # The pull is capped; the cable also moves with the tip task, within its speed limit.
        assert abs(res.dq[6]) <= ctrl.settings.cable_speed_max_m_s * DT + 1e-12
        q = res.q_next
    assert q[6] > 0.5 * 50 * ctrl.settings.posture_speed_max_m_s * DT  # it did pull
    assert np.linalg.norm(seed.robot.evaluate(q).p_tip - target) < 5e-6


# ---------------------------------------------------------------------------------------------
# Holding still


def _assert_held(res, q: np.ndarray) -> None:
    assert not res.ok
    assert res.status is not QpStatus.SOLVED
    assert np.array_equal(res.dq, np.zeros(7))
    assert np.array_equal(res.q_next, q)
    assert res.message


@pytest.mark.parametrize("target", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0, 0.0]], ids=str)
def test_bad_target_is_invalid_and_holds(seed, target) -> None:
    q = seed.q
    res = _ctrl(seed).step(q, np.array(target), DT)
    assert res.status is QpStatus.INVALID
    _assert_held(res, q)


@pytest.mark.parametrize("dt", [0.0, -0.008, math.nan, math.inf])
def test_bad_period_is_invalid_and_holds(seed, dt: float) -> None:
    q = seed.q
    res = _ctrl(seed).step(q, seed.robot.evaluate(q).p_tip, dt)
    assert res.status is QpStatus.INVALID
    _assert_held(res, q)


def test_bad_configuration_is_invalid(seed) -> None:
    q = seed.q
    q[2] = np.nan
    res = _ctrl(seed).step(q, seed.robot.evaluate(seed.q).p_tip, DT)
    assert res.status is QpStatus.INVALID and np.array_equal(res.dq, np.zeros(7))
    res = _ctrl(seed).step(np.zeros(6), np.zeros(3), DT)
    assert res.status is QpStatus.INVALID and res.q_next.shape == (7,)


class _Contradiction:
    """A row ``Δq_1 ≥ 1 rad``: contradicts the velocity box; optionally only from the n-th call on."""

    name = "contradiction"
    n_rows = 1

    def __init__(self, from_call: int = 0) -> None:
        self.from_call = from_call
        self.calls = 0

    def rows(self, ctx: StepContext) -> Rows:
        bad = self.calls >= self.from_call
        self.calls += 1
        G = np.zeros((1, 7))
        G[0, 0] = 1.0
        return Rows(G=G, lo=np.array([1.0 if bad else -1.0]), hi=np.array([2.0 if bad else 1.0]))


def _with_row(ctrl: Controller, c) -> Controller:
    ctrl.row_constraints.append(c)
    ctrl.n_rows += c.n_rows
    ctrl.solver = PiqpSolver(7, ctrl.n_rows)
    return ctrl


def test_infeasible_qp_holds_still(seed) -> None:
    ctrl = _with_row(_ctrl(seed), _Contradiction())
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [1e-4, 0, 0], DT)
    assert res.status in (QpStatus.INFEASIBLE, QpStatus.MAX_ITER, QpStatus.NUMERICS)
    _assert_held(res, q)


def test_failure_in_a_later_relinearization_holds_the_whole_step(seed) -> None:
    c = _Contradiction(from_call=1)  # the first solve is fine, the second infeasible
    ctrl = _with_row(_ctrl(seed, relinearizations=2), c)
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [1e-4, 0, 0], DT)
    assert c.calls == 2
    _assert_held(res, q)


def test_constraint_added_without_resizing_the_solver_holds(seed) -> None:
    ctrl = _ctrl(seed)
    ctrl.row_constraints.append(_Contradiction(from_call=10**9))  # harmless rows, but n_rows not updated
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [1e-4, 0, 0], DT)
    assert res.status is QpStatus.INVALID
    _assert_held(res, q)


def test_controller_recovers_after_an_infeasible_frame(seed) -> None:
    c = _Contradiction(from_call=0)
    ctrl = _with_row(_ctrl(seed, posture_weight=0.0, rcm_centering_weight=0.0), c)
    q = seed.q
    target = seed.robot.evaluate(q).p_tip + [5e-5, 0, 0]
    assert not ctrl.step(q, target, DT).ok
    c.from_call = 10**9  # the contradiction goes away
    res = ctrl.step(q, target, DT)
    _check_step(seed, ctrl, q, res, DT)
    assert np.linalg.norm(seed.robot.evaluate(res.q_next).p_tip - target) < 1e-6


@pytest.mark.parametrize("m", [7, 15])
def test_odd_polygon_sides_controller_moves(seed, m: int) -> None:
    ctrl = _ctrl(seed, polygon_sides=m)
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [5e-5, 0, 0], DT)
    _check_step(seed, ctrl, q, res, DT)


# ---------------------------------------------------------------------------------------------
# Settings


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("eps_m", 0.0),
        ("eps_m", 1e-2),
        ("eps_m", math.nan),
        ("polygon_sides", 2),
        ("polygon_sides", 65),
        ("polygon_sides", 16.0),
        ("weights", (1e-3,) * 6),
        ("weights", (1e-3,) * 6 + (-1.0,)),
        ("weights", (1e-3,) * 6 + (math.nan,)),
        ("relinearizations", 0),
        ("relinearizations", 6),
        ("relinearizations", 1.5),
        ("tip_speed_max_m_s", 0.0),
        ("tip_speed_max_m_s", 0.2),
        ("tip_speed_max_m_s", math.inf),
        ("joint_speed_max_rad_s", (1.0,) * 5),
        ("joint_speed_max_rad_s", (1.0,) * 5 + (0.0,)),
        ("joint_speed_max_rad_s", (1.0,) * 5 + (4.0,)),
        ("cable_speed_max_m_s", 0.0),
        ("cable_speed_max_m_s", 0.1),
        ("cable_speed_max_m_s", math.nan),
        ("entry_cone_deg", 4.0),
        ("entry_cone_deg", 81.0),
        ("entry_cone_deg", math.nan),
        ("rcm_centering_weight", -1.0),
        ("rcm_centering_weight", 11.0),
        ("rcm_centering_weight", math.inf),
    ],
)
def test_bad_setting_raises_naming_the_field(name: str, value) -> None:
    with pytest.raises(ControllerError, match=rf"controller\.{name}\b"):
        ControllerSettings(**{name: value})


def test_default_settings_are_valid_and_controller_error_is_a_value_error() -> None:
    s = ControllerSettings()
    assert s.eps_m == 1e-3 and s.polygon_sides == 16 and s.relinearizations == 1
    assert issubclass(ControllerError, ValueError)


@pytest.mark.parametrize(
    ("rcm", "axis"),
    [([np.nan, 0, 0], [0, 0, -1]), ([0, 0], [0, 0, -1]), ([0, 0, 0], [0, 0, 0]), ([0, 0, 0], [np.nan, 0, 1])],
)
def test_bad_entry_raises(seed, rcm, axis) -> None:
    with pytest.raises(ControllerError):
        Controller(seed.robot, rcm, axis)


def test_entry_axis_is_normalized(seed) -> None:
    ctrl = Controller(seed.robot, seed.r, 3.0 * seed.n)
    assert np.allclose(ctrl.entry_axis, seed.n, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Re-linearization


@pytest.mark.parametrize(
    ("dt", "offset"),
    [(0.05, (5e-4, 0, 0)), (0.05, (3e-4, -3e-4, 2e-4)), (0.1, (0, 1e-3, 0)), (0.1, (0, 0, -1e-3))],
)
def test_two_relinearizations_no_worse_than_one(seed, dt: float, offset) -> None:
    q = seed.q
    target = seed.robot.evaluate(q).p_tip + np.array(offset)
    errors = []
    for k in (1, 2):
        ctrl = _ctrl(seed, relinearizations=k, posture_weight=0.0, rcm_centering_weight=0.0)
        res = ctrl.step(q, target, dt)
        _check_step(seed, ctrl, q, res, dt)
        errors.append(float(np.linalg.norm(seed.robot.evaluate(res.q_next).p_tip - target)))
    e1, e2 = errors
    assert e2 <= e1
    if e1 > 1e-6:  # where the larger step is visibly nonlinear, K = 2 fixes most of it
        assert e2 < 0.1 * e1
