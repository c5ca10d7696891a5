"""The compiled control step (``control.kernel``, numba) against the NumPy path: the same QP, the same steps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.control import Polyline
from workstation.control.constraints import Rows, StepContext
from workstation.control.controller import Controller, load_kernel
from workstation.control.qp import PiqpSolver, QpStatus

pytest.importorskip("numba")

DT = 1 / 125


def _ctrl(seed, compiled: bool, **overrides) -> Controller:
    ctrl = Controller(seed.robot, seed.r, seed.n, replace(seed.settings, **overrides), compiled=compiled)
    assert ctrl.compiled is compiled
    return ctrl


def _kernel_qp(ctrl: Controller, q, q_start, tip_start, first: bool, target, dt: float) -> list[np.ndarray]:
    """``(P, c, G, h_l, h_u, x_l, x_u)`` as the kernel's ``build`` writes them."""
    f = ctrl._fused
    k = f.kernel
    tip = np.array(tip_start, dtype=float)
    code = k.build(
        np.array(q, dtype=float), np.array(q_start, dtype=float), tip, first, np.array(target, dtype=float), dt,
        f.cst, f.scratch, f.out,
    )  # fmt: skip
    assert code == k.OK
    return [a.copy() for a in (f.P, f.c, f.G, f.h_l, f.h_u, f.x_l, f.x_u)]


def _numpy_qp(ctrl: Controller, q, q_start, tip_start, target, dt: float) -> list[np.ndarray]:
    prob, _ = ctrl.build(np.asarray(q, dtype=float), np.asarray(q_start, dtype=float), tip_start, target, dt)
    return [np.array(a) for a in prob.scaled()]


def _assert_same_qp(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    for name, x, y in zip(("P", "c", "G", "h_l", "h_u", "x_l", "x_u"), a, b, strict=True):
        assert x.shape == y.shape, name
        assert np.array_equal(np.isinf(x), np.isinf(y)), name
        fin = np.isfinite(y)
        scale = max(1.0, float(np.abs(y[fin]).max()) if fin.any() else 1.0)
        np.testing.assert_allclose(x[fin], y[fin], rtol=0, atol=1e-13 * scale, err_msg=name)


joint_offsets = st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6).map(np.array)
small = st.lists(st.floats(-5e-3, 5e-3), min_size=3, max_size=3).map(np.array)


@settings(max_examples=150, deadline=None)
@given(
    dq=joint_offsets,
    cable=st.one_of(st.just(0.0), st.just(0.009), st.floats(0.0, 0.009)),
    target=small,
    dt=st.sampled_from([DT, 0.002, 0.02, 0.1]),
    moved=st.one_of(st.none(), st.lists(st.floats(-2e-3, 2e-3), min_size=7, max_size=7).map(np.array)),
    sides=st.sampled_from([16, 15, 7]),
)
def test_kernel_builds_the_numpy_paths_qp(seed, dq, cable, target, dt, moved, sides) -> None:
    """Any state (the shaft off the RCM by centimetres, so the polygon and the shaft range relax;
    the cable at either end; a later re-linearization with the budgets partly used)."""
    ctrl_c = _ctrl(seed, True, polygon_sides=sides)
    ctrl_n = _ctrl(seed, False, polygon_sides=sides)
    q = seed.q
    q[:6] += dq
    q[6] = cable
    goal = seed.robot.evaluate(q).p_tip + target
    if moved is None:  # the period's first linearization
        tip0 = seed.robot.evaluate(q).p_tip
        a = _kernel_qp(ctrl_c, q, q, tip0, True, goal, dt)
        b = _numpy_qp(ctrl_n, q, q, None, goal, dt)
    else:
        q_start = q - moved
        tip0 = seed.robot.evaluate(q_start).p_tip
        a = _kernel_qp(ctrl_c, q, q_start, tip0, False, goal, dt)
        b = _numpy_qp(ctrl_n, q, q_start, tip0, goal, dt)
    _assert_same_qp(a, b)


def _seed_targets(seed, n: int, dt: float) -> list[np.ndarray]:
    path = Polyline.through(np.vstack([seed.robot.evaluate(seed.q).p_tip, seed.scenario.path_array()]))
    v = seed.scenario.speed_m_s
    return [path.at(v * dt * (k + 1)) for k in range(n)]


@pytest.mark.parametrize("relin", [1, 2])
def test_compiled_steps_equal_numpy_steps(seed, relin: int) -> None:
    # The QPs agree to the last bits; piqp's answers then differ by ~1e-12 rad along the directions
    # only the 1e-4 regularization weighs (the tip, the RCM and the posture rows see ~1e-16 m).
    dt = DT
    ctrl_c = _ctrl(seed, True, relinearizations=relin)
    ctrl_n = _ctrl(seed, False, relinearizations=relin)
    qc = qn = seed.q
    for target in _seed_targets(seed, 300, dt):
        rc = ctrl_c.step(qc, target, dt)
        rn = ctrl_n.step(qn, target, dt)
        assert rc.status is rn.status is QpStatus.SOLVED, (rc.message, rn.message)
        assert rc.iterations == rn.iterations
        np.testing.assert_allclose(rc.q_next, rn.q_next, rtol=0, atol=1e-10)
        assert rc.tip_m is not None and rn.tip_m is not None
        np.testing.assert_allclose(rc.tip_m, rn.tip_m, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(rc.dq, rc.q_next - qc)
        np.testing.assert_allclose(rc.tip_m, seed.robot.evaluate(rc.q_next).p_tip, rtol=0, atol=1e-15)
        np.testing.assert_allclose(rn.tip_m, seed.robot.evaluate(rn.q_next).p_tip, rtol=0, atol=1e-15)
        qc, qn = rc.q_next, rn.q_next


def test_shortened_steps_keep_the_limits_on_both_paths(seed) -> None:
    """Long periods toward far targets: the true tip motion exceeds the linearized budget and the
    step is cut back. Steps this long make piqp's answer sensitive (a bit's difference in the QP
    can cost it one more iteration, which moves the answer by ~1e-5 rad along the directions only
    the regularization weighs), so each path is held to the limits, not to the other's bits."""
    q = seed.q
    q[6] = 0.006
    tip0 = seed.robot.evaluate(q).p_tip
    v_dt = seed.settings.tip_speed_max_m_s * 0.2
    for compiled in (True, False):
        ctrl = _ctrl(seed, compiled)
        shortened = 0
        for off in ([1e-2, 0, 0], [0, 1e-2, 0], [0, 0, 1e-2], [-1e-2, 5e-3, 0], [5e-3, -1e-2, 5e-3]):
            res = ctrl.step(q, tip0 + np.array(off), 0.2)
            assert res.ok, res.message
            moved = float(np.linalg.norm(seed.robot.evaluate(res.q_next).p_tip - tip0))
            assert moved <= v_dt * (1 + 1e-12)
            assert seed.robot.rcm_distance(res.q_next, seed.r) <= ctrl.rcm_guard_m
            shortened += moved < 0.6 * v_dt  # cut back to α ≤ 1/2 of the solved step
        assert shortened >= 1


class _Contradiction:
    """``Δq_1 ≥ 1 rad``: contradicts the velocity box."""

    name = "contradiction"
    n_rows = 1

    def rows(self, ctx: StepContext) -> Rows:
        G = np.zeros((1, 7))
        G[0, 0] = 1.0
        return Rows(G=G, lo=np.array([1.0]), hi=np.array([2.0]))


def test_an_added_constraint_is_never_skipped_by_the_kernel(seed) -> None:
    # The kernel implements the standard rows only: with one more, the step runs the NumPy path,
    # which sees the contradiction and holds.
    ctrl = _ctrl(seed, True)
    ctrl.row_constraints.append(_Contradiction())
    ctrl.n_rows += 1
    ctrl.solver = PiqpSolver(7, ctrl.n_rows)
    assert not ctrl.compiled
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [1e-4, 0, 0], DT)
    assert not res.ok and np.array_equal(res.q_next, q)


def test_a_controller_made_with_other_tasks_or_rows_is_not_fused(seed) -> None:
    from workstation.control.fused import FusedStep
    from workstation.control.tasks import TipTracking

    ctrl = _ctrl(seed, False)
    assert FusedStep.supports(ctrl)
    ctrl.tasks = [*ctrl.tasks, TipTracking()]
    assert not FusedStep.supports(ctrl)
    ctrl = _ctrl(seed, False)
    ctrl.row_constraints = [*ctrl.row_constraints[:3], _Contradiction(), ctrl.row_constraints[3]]
    assert not FusedStep.supports(ctrl)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_solution_violating_its_rows_is_not_applied(seed, compiled: bool) -> None:
    ctrl = _ctrl(seed, compiled)
    ctrl.solver.feasibility_tol_m = -1.0  # every answer now counts as violating
    q = seed.q
    res = ctrl.step(q, seed.robot.evaluate(q).p_tip + [1e-4, 0, 0], DT)
    assert res.status is QpStatus.NUMERICS and "violates a row" in res.message
    assert np.array_equal(res.q_next, q) and not res.dq.any()


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("bad", ["q", "target"])
def test_non_finite_input_holds(seed, compiled: bool, bad: str) -> None:
    ctrl = _ctrl(seed, compiled)
    q = seed.q
    target = seed.robot.evaluate(q).p_tip
    if bad == "q":
        q[3] = np.inf
    else:
        target = target + [np.nan, 0, 0]
    res = ctrl.step(q, target, DT)
    assert res.status is QpStatus.INVALID and "finite" in res.message and not res.dq.any()


def test_any_array_layout_is_accepted(seed) -> None:
    """Strided, read-only or integer-free views are copied into the kernel's own buffers."""
    ctrl = _ctrl(seed, True)
    q = seed.q
    target = seed.robot.evaluate(q).p_tip + [1e-4, 0, 0]
    ref = _ctrl(seed, True).step(q, target, DT)
    strided = np.repeat(q, 2)[::2]
    frozen = target.copy()
    frozen.flags.writeable = False
    res = ctrl.step(strided, frozen, DT)
    assert res.ok
    np.testing.assert_array_equal(res.q_next, ref.q_next)


def test_workstation_jit_0_selects_the_numpy_path(seed, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WORKSTATION_JIT", "0")
    assert load_kernel() is None
    assert not Controller(seed.robot, seed.r, seed.n, seed.settings).compiled
    monkeypatch.delenv("WORKSTATION_JIT")
    assert Controller(seed.robot, seed.r, seed.n, seed.settings).compiled


def test_a_tool_with_a_mount_offset_runs_the_same_on_both_paths(seed) -> None:
    """A pivot-calibrated tool (``ToolGeometry.mount_offset_m``): the kernel builds the NumPy path's
    QP and steps with it, and it is the offset tool's QP (the shaft passes 1 mm from the nominal's)."""
    from workstation.kinematics import RobotModel
    from workstation.kinematics.coupled import ToolGeometry

    robot = RobotModel(seed.robot.snake, ToolGeometry(mount_offset_m=(0.0008, -0.0006, 0.0003)))
    q = seed.q
    st = robot.state(q)
    r = st.p_snakebase - seed.insertion_m * st.axis
    assert seed.robot.rcm_distance(q, r) > 0.9e-3 and robot.rcm_distance(q, r) < 1e-12
    ctrl_c = Controller(robot, r, seed.n, seed.settings, compiled=True)
    ctrl_n = Controller(robot, r, seed.n, seed.settings, compiled=False)
    assert ctrl_c.compiled
    goal = st.p_tip + np.array([1e-3, -5e-4, 2e-4])
    _assert_same_qp(_kernel_qp(ctrl_c, q, q, st.p_tip, True, goal, DT), _numpy_qp(ctrl_n, q, q, None, goal, DT))
    qc = qn = q
    for target in _seed_targets(seed, 100, DT):
        target = target + (st.p_tip - seed.robot.evaluate(seed.q).p_tip)
        rc, rn = ctrl_c.step(qc, target, DT), ctrl_n.step(qn, target, DT)
        assert rc.status is rn.status is QpStatus.SOLVED, (rc.message, rn.message)
        np.testing.assert_allclose(rc.q_next, rn.q_next, rtol=0, atol=1e-10)
        np.testing.assert_allclose(rc.tip_m, robot.evaluate(rc.q_next).p_tip, rtol=0, atol=1e-15)
        assert robot.rcm_distance(rc.q_next, r) <= seed.settings.eps_m
        qc, qn = rc.q_next, rn.q_next
