"""The QP's tasks: rows that give the cost their docstrings state, with the gradient and Hessian of
the nonlinear cost they linearize (finite differences on the true kinematics)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from workstation.control.constraints import StepContext
from workstation.control.constraints.rcm import perpendicular_basis, reference_direction
from workstation.control.controller import Controller
from workstation.control.tasks import Posture, RcmCentering, Regularization, TaskRows, TipTracking

DT = 0.008
SEEDS = range(4)


def _q(seed, rng: np.random.Generator) -> np.ndarray:
    """A configuration near the docked pose, the cable anywhere in its range."""
    q = seed.q + np.append(rng.uniform(-0.05, 0.05, 6), 0.0)
    q[6] = rng.uniform(0.0, 0.009)
    return q


def _ctx(seed, q: np.ndarray, rcm: np.ndarray | None = None, target: np.ndarray | None = None) -> StepContext:
    """The controller's context at ``q`` (the fused ``linearize``, as on the hot path)."""
    r = seed.r if rcm is None else rcm
    st, cp = seed.robot.linearize(q, r)
    return StepContext(
        q=q,
        q_start=q,
        tip_start_m=st.p_tip,
        dt_s=DT,
        state=st,
        closest=cp,
        rcm_m=r,
        entry_axis=seed.n,
        E=perpendicular_basis(st.axis, reference_direction(seed.n)),
        target_m=target,
    )


def _cost(rows: TaskRows, dq: np.ndarray) -> float:
    e = rows.A @ dq - rows.b
    return float(e @ e)


def _gradient(f: Callable[[np.ndarray], float], h: float = 1e-6) -> np.ndarray:
    """Central differences of ``f`` at Δq = 0."""
    g = np.zeros(7)
    for i in range(7):
        e = np.zeros(7)
        e[i] = h
        g[i] = (f(e) - f(-e)) / (2 * h)
    return g


def _hessian(f: Callable[[np.ndarray], float], h: float = 1e-6) -> np.ndarray:
    """Central second differences of ``f`` at Δq = 0."""
    H = np.zeros((7, 7))
    for i in range(7):
        for j in range(7):
            ei, ej = np.zeros(7), np.zeros(7)
            ei[i], ej[j] = h, h
            H[i, j] = (f(ei + ej) - f(ei - ej) - f(-ei + ej) + f(-ei - ej)) / (4 * h * h)
    return H


def _check_derivatives(rows: TaskRows, true_cost: Callable[[np.ndarray], float], hessian: bool) -> None:
    """The rows' gradient ``−2 Aᵀ b`` (and, where the residual is zero, Hessian ``2 AᵀA``) match
    finite differences of the nonlinear cost they linearize."""
    A, b = rows.A.copy(), rows.b.copy()
    g = -2 * A.T @ b
    g_fd = _gradient(true_cost)
    assert np.allclose(g_fd, g, rtol=1e-5, atol=1e-6 * np.abs(g).max() + 1e-9), (g_fd, g)
    if hessian:
        H = 2 * A.T @ A
        H_fd = _hessian(true_cost)
        assert np.allclose(H_fd, H, rtol=0, atol=1e-5 * np.abs(H).max()), np.abs(H_fd - H).max()


# ---------------------------------------------------------------------------------------------
# Tip tracking


@pytest.mark.parametrize("k", SEEDS)
def test_tip_rows_give_the_tip_error_cost(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    q = _q(seed, rng)
    target = seed.robot.evaluate(q).p_tip + rng.normal(0, 1e-3, 3)
    ctx = _ctx(seed, q, target=target)
    task = TipTracking()
    rows = task.rows(ctx)
    assert rows.A.shape == (task.n_rows, 7) and rows.b.shape == (task.n_rows,)
    st = seed.robot.evaluate(q)
    for dq in rng.normal(0, 1e-3, (5, 7)):
        e = st.p_tip + st.J_tip @ dq - target
        assert _cost(rows, dq) == pytest.approx(float(e @ e), rel=1e-12, abs=1e-24)

    def true_cost(dq: np.ndarray) -> float:
        e = seed.robot.evaluate(q + dq).p_tip - target
        return float(e @ e)

    _check_derivatives(rows, true_cost, hessian=False)


@pytest.mark.parametrize("k", SEEDS)
def test_tip_hessian_on_target_is_the_true_one(seed, k: int) -> None:
    """With the tip on target the residual is zero, so ``2 J_tipᵀ J_tip`` is the true Hessian."""
    q = _q(seed, np.random.default_rng(k))
    target = seed.robot.evaluate(q).p_tip
    rows = TipTracking().rows(_ctx(seed, q, target=target))

    def true_cost(dq: np.ndarray) -> float:
        e = seed.robot.evaluate(q + dq).p_tip - target
        return float(e @ e)

    _check_derivatives(rows, true_cost, hessian=True)


def test_tip_tracking_needs_a_target(seed) -> None:
    with pytest.raises(ValueError, match="target"):
        TipTracking().rows(_ctx(seed, seed.q))


# ---------------------------------------------------------------------------------------------
# RCM centering


def _centering_cost(seed, q: np.ndarray, ctx: StepContext, w_c: float) -> Callable[[np.ndarray], float]:
    """``w_c² ‖E (c(q + Δq) − r)‖²`` with ``E`` frozen at ``q``, on the true kinematics."""

    def f(dq: np.ndarray) -> float:
        c = seed.robot.closest_point(seed.robot.evaluate(q + dq), ctx.rcm_m).c
        e = w_c * (ctx.E @ (c - ctx.rcm_m))
        return float(e @ e)

    return f


@pytest.mark.parametrize("k", SEEDS)
def test_centering_rows_give_the_offset_cost(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    q = _q(seed, rng)
    rcm = seed.r + rng.normal(0, 5e-4, 3)
    ctx = _ctx(seed, q, rcm=rcm)
    task = RcmCentering(0.37)
    rows = task.rows(ctx)
    assert rows.A.shape == (task.n_rows, 7) and rows.b.shape == (task.n_rows,)
    cp = seed.robot.closest_point(seed.robot.evaluate(q), rcm)
    for dq in rng.normal(0, 1e-3, (5, 7)):
        e = ctx.E @ (cp.c + cp.J_c @ dq - rcm)
        assert _cost(rows, dq) == pytest.approx(0.37**2 * float(e @ e), rel=1e-9, abs=1e-24)
    _check_derivatives(rows, _centering_cost(seed, q, ctx, 0.37), hessian=False)


@pytest.mark.parametrize("k", SEEDS)
def test_centering_hessian_with_the_rcm_on_the_axis_is_the_true_one(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    q = _q(seed, rng)
    rcm = seed.robot.closest_point(seed.robot.evaluate(q), seed.r).c  # on the axis: zero residual
    ctx = _ctx(seed, q, rcm=rcm)
    rows = RcmCentering(2.0).rows(ctx)
    assert np.allclose(rows.b, 0.0, atol=1e-15)
    _check_derivatives(rows, _centering_cost(seed, q, ctx, 2.0), hessian=True)


def test_centering_without_the_fused_jacobian_gives_the_same_rows(seed) -> None:
    q = _q(seed, np.random.default_rng(7))
    ctx = _ctx(seed, q)
    cp = seed.robot.closest_point(ctx.state, seed.r)
    assert cp.J_c_u is None
    task = RcmCentering(0.5)
    fused = task.rows(ctx)
    A, b = fused.A.copy(), fused.b.copy()
    plain = task.rows(ctx._replace(closest=cp))
    assert np.allclose(plain.A, A, rtol=1e-12, atol=1e-15) and np.allclose(plain.b, b, rtol=1e-12, atol=1e-18)


def test_centering_weight_zero_gives_zero_rows_and_negative_raises(seed) -> None:
    rows = RcmCentering(0.0).rows(_ctx(seed, seed.q))
    assert not np.any(rows.A) and not np.any(rows.b)
    with pytest.raises(ValueError):
        RcmCentering(-0.1)
    with pytest.raises(ValueError):
        RcmCentering(float("nan"))


# ---------------------------------------------------------------------------------------------
# Posture


def _posture(seed, weight: float = 0.3, cable_m: float = 0.0045, middle_m: float | None = None) -> Posture:
    tool = seed.robot.tool
    return Posture(weight, cable_m, 0.5 * tool.shaft_len_m if middle_m is None else middle_m, 1.0, 0.003)


def _posture_cost(seed, q: np.ndarray, task: Posture) -> Callable[[np.ndarray], float]:
    """The docstring's cost on the true shaft arc length, the pulls frozen at ``q``."""
    s0 = seed.robot.closest_point(seed.robot.evaluate(q), seed.r).s
    v = task.speed_max_m_s * DT
    k_dt = task.gain_per_s * DT
    d_cable = float(np.clip(k_dt * (task.cable_preferred_m - q[6]), -v, v))
    d_shaft = float(np.clip(k_dt * (task.shaft_middle_m - s0), -v, v))

    def f(dq: np.ndarray) -> float:
        s = seed.robot.closest_point(seed.robot.evaluate(q + dq), seed.r).s
        return task.weight**2 * ((dq[6] - d_cable) ** 2 + (s - s0 - d_shaft) ** 2)

    return f


@pytest.mark.parametrize("k", SEEDS)
def test_posture_rows_give_the_documented_cost(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    q = _q(seed, rng)
    ctx = _ctx(seed, q)
    task = _posture(seed, middle_m=ctx.closest.s + rng.uniform(-4e-3, 4e-3))
    rows = task.rows(ctx)
    assert rows.A.shape == (task.n_rows, 7) and rows.b.shape == (task.n_rows,)
    cp = seed.robot.closest_point(seed.robot.evaluate(q), seed.r)
    v = task.speed_max_m_s * DT
    d_cable = np.clip(task.gain_per_s * DT * (task.cable_preferred_m - q[6]), -v, v)
    d_shaft = np.clip(task.gain_per_s * DT * (task.shaft_middle_m - cp.s), -v, v)
    for dq in rng.normal(0, 1e-3, (5, 7)):
        direct = task.weight**2 * ((dq[6] - d_cable) ** 2 + (cp.ds_dq @ dq - d_shaft) ** 2)
        assert _cost(rows, dq) == pytest.approx(direct, rel=1e-9, abs=1e-24)
    _check_derivatives(rows, _posture_cost(seed, q, task), hessian=False)


@pytest.mark.parametrize("k", SEEDS)
def test_posture_hessian_at_the_preferred_pose_is_the_true_one(seed, k: int) -> None:
    q = _q(seed, np.random.default_rng(k))
    ctx = _ctx(seed, q)
    task = _posture(seed, weight=0.8, cable_m=float(q[6]), middle_m=ctx.closest.s)  # zero residual
    rows = task.rows(ctx)
    assert np.array_equal(rows.b, np.zeros(2))
    _check_derivatives(rows, _posture_cost(seed, q, task), hessian=True)


@pytest.mark.parametrize("dt", [DT, 0.05])
def test_posture_pull_is_capped(seed, dt: float) -> None:
    q = seed.q
    q[6] = 0.0
    ctx = _ctx(seed, q)._replace(dt_s=dt)
    task = Posture(0.5, 0.009, ctx.closest.s - 0.05, gain_per_s=10.0, speed_max_m_s=0.003)
    rows = task.rows(ctx)
    v = 0.003 * dt
    # Both pulls are far beyond the cap: the cable up toward 9 mm, the RCM toward the shaft start.
    assert rows.b[0] == pytest.approx(0.5 * v, rel=1e-15) and rows.b[1] == pytest.approx(-0.5 * v, rel=1e-15)
    assert np.array_equal(rows.A[0], 0.5 * np.eye(7)[6])


def test_posture_rejects_negative_settings(seed) -> None:
    for args in ((-0.1, 1.0, 0.003), (0.3, -1.0, 0.003), (0.3, 1.0, -0.003)):
        with pytest.raises(ValueError):
            Posture(args[0], 0.0045, 0.05, args[1], args[2])


# ---------------------------------------------------------------------------------------------
# Regularization


def test_regularization_gives_its_diagonal(seed) -> None:
    rng = np.random.default_rng(3)
    w = rng.uniform(0, 1e-2, 7)
    task = Regularization(tuple(w))
    W = task.weights(_ctx(seed, seed.q))
    assert np.array_equal(W, w) and not W.flags.writeable
    for dq in rng.normal(0, 1e-2, (5, 7)):
        assert float((W * dq) @ (W * dq)) == pytest.approx(float(dq @ np.diag(w * w) @ dq), rel=1e-12)
    H_fd = _hessian(lambda dq: float((W * dq) @ (W * dq)), h=1e-2)
    assert np.allclose(H_fd, 2 * np.diag(w * w), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("w", [(1e-4,) * 6, (1e-4,) * 6 + (-1.0,), (1e-4,) * 6 + (float("inf"),)])
def test_regularization_rejects_bad_weights(w) -> None:
    with pytest.raises(ValueError):
        Regularization(w)


# ---------------------------------------------------------------------------------------------
# All of them in the controller


@pytest.mark.parametrize("k", SEEDS)
def test_tasks_reuse_their_arrays_from_step_to_step(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    ctx1, ctx2 = _ctx(seed, _q(seed, rng), target=seed.r), _ctx(seed, _q(seed, rng), target=seed.r)
    for task in (TipTracking(), RcmCentering(0.1), _posture(seed)):
        r1 = task.rows(ctx1)
        b1 = r1.b
        r2 = task.rows(ctx2)
        assert r2.b is b1, task.name
        if not isinstance(task, TipTracking):
            assert r2 is r1 and r2.A is r1.A, task.name
        else:
            assert r2.A is ctx2.state.J_tip


@pytest.mark.parametrize("k", SEEDS)
def test_controller_objective_is_the_sum_of_the_task_costs(seed, k: int) -> None:
    rng = np.random.default_rng(k)
    ctrl = Controller(seed.robot, seed.r, seed.n, replace(seed.settings, rcm_centering_weight=0.4))
    assert [t.name for t in ctrl.tasks] == ["tip", "rcm_centering", "posture"]
    q = _q(seed, rng)
    target = seed.robot.evaluate(q).p_tip + rng.normal(0, 1e-4, 3)
    prob, ctx = ctrl.build(q, q, None, target, DT)
    rows = [(r.A.copy(), r.b.copy()) for r in (t.rows(ctx) for t in ctrl.tasks)]
    assert np.array_equal(prob.J, np.concatenate([A for A, _ in rows]))
    assert np.array_equal(prob.dpos, np.concatenate([b for _, b in rows]))
    assert np.array_equal(prob.W, np.asarray(ctrl.settings.weights))
    W = ctrl.regularization.weights(ctx)
    for dq in rng.normal(0, 1e-3, (5, 7)):
        total = sum(float((A @ dq - b) @ (A @ dq - b)) for A, b in rows) + float((W * dq) @ (W * dq))
        assert prob.objective(dq) == pytest.approx(total, rel=1e-12)
