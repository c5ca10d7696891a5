"""Coupled robot: tip FK/Jacobian and the closest shaft point vs finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.kinematics import ur5
from workstation.kinematics.coupled import KinematicsError, RobotModel, ToolGeometry
from workstation.kinematics.snake import load_default

ROBOT = RobotModel(load_default())
H = 1e-6

q_strategy = st.tuples(*(st.floats(-3.0, 3.0) for _ in range(6)), st.floats(0.0002, 0.0088)).map(lambda t: np.array(t))
r_strategy = st.tuples(*(st.floats(-0.8, 0.8) for _ in range(3))).map(lambda t: np.array(t))


def _fd(f, q: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(7):
        # Scale the cable's step to its range (metres, not radians).
        h = H * (0.01 if i == 6 else 1.0)
        dq = np.zeros(7)
        dq[i] = h
        cols.append((f(q + dq) - f(q - dq)) / (2 * h))
    return np.column_stack(cols)


@settings(max_examples=60, deadline=None)
@given(q=q_strategy)
def test_tip_jacobian_matches_finite_differences(q: np.ndarray) -> None:
    J = ROBOT.state(q).J_tip
    J_fd = _fd(lambda x: ROBOT.evaluate(x).p_tip, q)
    assert np.allclose(J, J_fd, atol=1e-7, rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(q=q_strategy)
def test_full_tip_jacobian_angular_rows_are_the_flange_rate(q: np.ndarray) -> None:
    J6 = ROBOT.tip_jacobian_6x7(q)
    assert np.allclose(J6[:3], ROBOT.state(q).J_tip)
    R0 = ur5.fk_flange(q[:6])[:3, :3]
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = H
        dR = (ur5.fk_flange(q[:6] + dq)[:3, :3] - ur5.fk_flange(q[:6] - dq)[:3, :3]) / (2 * H)
        W = dR @ R0.T
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(J6[3:, i], omega, atol=1e-7)
    assert np.allclose(J6[3:, 6], 0.0)


@settings(max_examples=60, deadline=None)
@given(q=q_strategy, r=r_strategy)
def test_closest_point_jacobians_match_finite_differences(q: np.ndarray, r: np.ndarray) -> None:
    cp = ROBOT.closest_point(ROBOT.state(q), r)
    J_fd = _fd(lambda x: ROBOT.closest_point(ROBOT.evaluate(x), r).c, q)
    s_fd = _fd(lambda x: np.array([ROBOT.closest_point(ROBOT.evaluate(x), r).s]), q)[0]
    a_fd = _fd(lambda x: ROBOT.evaluate(x).axis, q)
    assert np.allclose(cp.J_c, J_fd, atol=1e-6, rtol=1e-6)
    assert np.allclose(cp.ds_dq, s_fd, atol=1e-6, rtol=1e-6)
    assert np.allclose(cp.da_dq, a_fd, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(q=q_strategy, r=r_strategy)
def test_closest_point_is_the_perpendicular_foot(q: np.ndarray, r: np.ndarray) -> None:
    st_ = ROBOT.state(q)
    cp = ROBOT.closest_point(st_, r)
    # u ⟂ axis, and c on the axis line through the shaft start.
    assert abs(cp.u @ st_.axis) < 1e-12
    assert np.linalg.norm(np.cross(cp.c - st_.p_shaft_start, st_.axis)) < 1e-12
    # No other axis point is closer.
    for t in (-0.01, 0.01):
        other = cp.c + t * st_.axis
        assert np.linalg.norm(r - other) >= cp.distance_m


def test_tool_frames_follow_the_flange() -> None:
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.4, 0.0])
    T6 = ur5.fk_flange(q[:6])
    st_ = ROBOT.state(q)
    tool = ToolGeometry()
    assert np.allclose(st_.p_snakebase, T6[:3, 3] + tool.flange_to_snakebase_m * T6[:3, 2])
    assert np.allclose(st_.p_shaft_start, T6[:3, 3] + tool.actuation_len_m * T6[:3, 2])
    # The tip is p_base_tip = (p_x, 0, p_z) in the snake base frame (= flange axes).
    px, pz, _, _ = ROBOT.snake.tip(0.0)
    assert np.allclose(st_.p_tip, st_.p_snakebase + px * T6[:3, 0] + pz * T6[:3, 2], atol=1e-12)
    assert abs(pz - 0.035) < 1e-3 and abs(px) < 1e-3  # straight at q_sdm = 0
    assert np.allclose(ROBOT.T_world_snakebase(q)[:3, 3], st_.p_snakebase)


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros(8), np.array([0, 0, 0, 0, 0, np.nan, 0])])
def test_bad_configuration_is_rejected(bad: np.ndarray) -> None:
    with pytest.raises(KinematicsError):
        ROBOT.state(bad)


@settings(max_examples=60, deadline=None)
@given(q=q_strategy, r=r_strategy)
def test_fused_linearization_equals_the_separate_calls(q: np.ndarray, r: np.ndarray) -> None:
    st_, cp = ROBOT.linearize(q, r)
    st2 = ROBOT.evaluate(q)
    cp2 = ROBOT.closest_point(st2, r)
    pairs = [
        (st_.p_tip, st2.p_tip), (st_.J_tip, st2.J_tip), (st_.axis, st2.axis), (st_.p_shaft_start, st2.p_shaft_start),
        (st_.p_snakebase, st2.p_snakebase), (st_.arm.z, st2.arm.z), (st_.arm.o, st2.arm.o), (st_.arm.R, st2.arm.R),
        (st_.arm.p, st2.arm.p), (cp.c, cp2.c), (cp.u, cp2.u), (cp.J_c, cp2.J_c), (cp.ds_dq, cp2.ds_dq),
        (cp.da_dq, cp2.da_dq),
    ]  # fmt: skip
    for a, b in pairs:
        assert np.allclose(a, b, atol=1e-13)
    assert cp.s == pytest.approx(cp2.s, abs=1e-13)
    assert cp.J_c_u is not None and np.array_equal(cp.J_c_u[:, :7], cp.J_c) and np.array_equal(cp.J_c_u[:, 7], cp.u)
    d, tip = ROBOT.rcm_distance_and_tip(q, r)
    assert d == pytest.approx(cp2.distance_m, abs=1e-13) and np.allclose(tip, st2.p_tip, atol=1e-13)


def test_evaluate_many_equals_evaluate_and_closest_point() -> None:
    rng = np.random.default_rng(5)
    qs = np.column_stack([rng.uniform(-6, 6, (200, 6)), rng.uniform(0, 0.009, 200)])
    r = np.array([0.42, 0.1, 0.05])
    many = ROBOT.evaluate_many(qs, r)
    for i, q in enumerate(qs):
        st_ = ROBOT.evaluate(q)
        cp = ROBOT.closest_point(st_, r)
        np.testing.assert_allclose(many.R[i], st_.arm.R, rtol=0, atol=1e-14)
        np.testing.assert_allclose(many.p_snakebase[i], st_.p_snakebase, rtol=0, atol=1e-14)
        np.testing.assert_allclose(many.p_tip[i], st_.p_tip, rtol=0, atol=1e-14)
        assert many.rcm_dist[i] == pytest.approx(cp.distance_m, abs=1e-14)


def test_shaft_arc_is_closest_point_s_bit_for_bit() -> None:
    # recording.export recomputes shaft_s_m with closest_point; simulate writes shaft_arc_m.
    rng = np.random.default_rng(6)
    r = np.array([0.42, 0.1, 0.05])
    for _ in range(300):
        q = np.append(rng.uniform(-6, 6, 6), rng.uniform(0, 0.009))
        assert ROBOT.shaft_arc_m(q, r) == ROBOT.closest_point(ROBOT.evaluate(q), r).s


def test_evaluate_many_rejects_bad_shape() -> None:
    with pytest.raises(KinematicsError, match="shape"):
        ROBOT.evaluate_many(np.zeros((3, 6)), np.zeros(3))
