"""``QpProblem`` + ``PiqpSolver`` against problems with known solutions and exact references."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.control.qp import SCALE, PiqpSolver, QpProblem, QpStatus

INF = np.inf


def _problem(J, dpos, W, G, lo, hi, x_lo, x_hi) -> QpProblem:
    f = lambda a: np.asarray(a, dtype=float)  # noqa: E731
    return QpProblem(J=f(J), dpos=f(dpos), W=f(W), G=f(G), lo=f(lo), hi=f(hi), x_lo=f(x_lo), x_hi=f(x_hi))


def _solve(prob: QpProblem):
    return PiqpSolver(prob.n, prob.k).solve(prob)


def _wide(n: int, big: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, -big), np.full(n, big)


# ---------------------------------------------------------------------------------------------
# Known solutions


def test_unconstrained_least_squares_matches_normal_equations() -> None:
    rng = np.random.default_rng(3)
    n, t, k = 7, 5, 4
    J = rng.normal(size=(t, n)) * 0.4
    dpos = rng.normal(size=t) * 2e-3
    W = rng.uniform(1e-2, 1e-1, n)
    # Rows and bounds far away from the solution: never active.
    G = rng.normal(size=(k, n))
    lo, hi = _wide(k)
    x_lo, x_hi = _wide(n)
    prob = _problem(J, dpos, W, G, lo, hi, x_lo, x_hi)
    res = _solve(prob)
    assert res.status is QpStatus.SOLVED and res.ok
    normal = np.linalg.solve(J.T @ J + np.diag(W * W), J.T @ dpos)
    stacked = np.linalg.lstsq(np.vstack([J, np.diag(W)]), np.concatenate([dpos, np.zeros(n)]), rcond=None)[0]
    assert np.allclose(normal, stacked, rtol=1e-10, atol=1e-15)
    assert np.max(np.abs(res.dq - normal)) <= 1e-10 * max(1.0, np.max(np.abs(normal)))
    assert prob.objective(res.dq) == pytest.approx(prob.objective(normal), rel=1e-9)
    assert prob.max_violation(res.dq) == 0.0


def test_free_rows_with_infinite_bounds_are_solvable() -> None:
    J = np.eye(3)
    dpos = np.array([1e-3, -2e-3, 5e-4])
    prob = _problem(J, dpos, np.zeros(3), [[1.0, 0, 0]], [-INF], [INF], np.full(3, -INF), np.full(3, INF))
    res = _solve(prob)
    assert res.status is QpStatus.SOLVED
    assert np.allclose(res.dq, dpos, atol=1e-12)


def test_separable_box_active_solution_is_the_clipped_minimizer() -> None:
    # J = I, diagonal W: each coordinate minimizes (x − d)² + w² x², i.e. x = d / (1 + w²), then clipped.
    # (No coordinate's minimizer lies exactly on its bound: such weakly active bounds are only met to
    # ~√tol by an interior-point solver.)
    d = np.array([4e-3, -3e-3, 5e-4, -5e-4])
    w = np.array([0.5, 1.0, 0.0, 2.0])
    x_lo = np.array([-1e-3, -1e-3, -1e-3, -1e-3])
    x_hi = np.array([2e-3, 1e-3, 1e-3, 1e-3])
    G = np.zeros((1, 4))
    prob = _problem(np.eye(4), d, w, G, [-1.0], [1.0], x_lo, x_hi)
    res = _solve(prob)
    assert res.ok
    expected = np.clip(d / (1 + w * w), x_lo, x_hi)
    # Coordinates 0 and 1 hit their bounds, 2 and 3 are interior.
    assert expected[0] == x_hi[0] and expected[1] == x_lo[1]
    assert np.allclose(res.dq, expected, atol=1e-11, rtol=0)
    assert prob.max_violation(res.dq) <= 1e-9


def test_two_sided_rows_active_give_the_slab_projection() -> None:
    # min ‖x − d‖² s.t. lo ≤ g_i·x ≤ hi: with orthogonal g_i each active row projects d onto its plane.
    d = np.array([3e-3, 1e-3, -2e-3])
    g1 = np.array([1.0, 1.0, 0.0])  # g1·d = 4e-3 > hi = 1e-3: upper side active
    g2 = np.array([1.0, -1.0, 1.0])  # g2·d = 0 < lo = 1e-3: lower side active
    g3 = np.array([1.0, -1.0, -2.0])  # g3 ⟂ g1, g2; g3·d = 6e-3 inside [−1, 1]: inactive
    G = np.vstack([g1, g2, g3])
    lo = np.array([-1e-3, 1e-3, -1.0])
    hi = np.array([1e-3, 2e-3, 1.0])
    prob = _problem(np.eye(3), d, np.zeros(3), G, lo, hi, *_wide(3))
    res = _solve(prob)
    assert res.ok
    x = d - (g1 @ d - hi[0]) * g1 / (g1 @ g1) + (lo[1] - g2 @ d) * g2 / (g2 @ g2)
    assert g1 @ x == pytest.approx(hi[0], abs=1e-15)
    assert g2 @ x == pytest.approx(lo[1], abs=1e-15)
    assert np.allclose(res.dq, x, atol=1e-11, rtol=0)
    assert prob.max_violation(res.dq) <= 1e-9
    assert prob.objective(res.dq) == pytest.approx(float((x - d) @ (x - d)), rel=1e-9)


def test_scaled_problem_has_the_same_objective_in_millimetres() -> None:
    rng = np.random.default_rng(5)
    J = rng.normal(size=(5, 7))
    d = rng.normal(size=5) * 1e-3
    W = rng.uniform(0, 0.1, 7)
    prob = _problem(J, d, W, rng.normal(size=(2, 7)), [-1, -2], [1, 2], *_wide(7))
    P, c, G, h_l, h_u, x_l, x_u = prob.scaled()
    assert P.flags.f_contiguous and G.flags.f_contiguous
    assert np.array_equal(h_l, prob.lo * SCALE) and np.array_equal(x_u, prob.x_hi * SCALE)
    for _ in range(5):
        dq = rng.normal(size=7) * 1e-3
        x = SCALE * dq
        # piqp's cost ½ xᵀPx + cᵀx is half the objective in mm², less its constant ½‖Δpos_mm‖².
        quad = 0.5 * x @ P @ x + c @ x + 0.5 * SCALE**2 * float(d @ d)
        assert quad == pytest.approx(0.5 * SCALE**2 * prob.objective(dq), rel=1e-10)


# ---------------------------------------------------------------------------------------------
# Failures: hold still (dq = 0) with a status


def test_lower_bound_above_upper_bound_is_infeasible() -> None:
    prob = _problem(np.eye(3), [1e-3, 0, 0], np.zeros(3), [[1.0, 0, 0]], [2e-3], [1e-3], *_wide(3))
    res = _solve(prob)
    assert res.status is QpStatus.INFEASIBLE and not res.ok
    assert np.array_equal(res.dq, np.zeros(3))
    box = _problem(np.eye(3), [1e-3, 0, 0], np.zeros(3), [[1.0, 0, 0]], [-1], [1], [0, 1e-3, 0], [1, 0, 1])
    res = _solve(box)
    assert res.status is QpStatus.INFEASIBLE and np.array_equal(res.dq, np.zeros(3))


def test_contradictory_rows_are_detected_by_the_solver_and_it_recovers() -> None:
    # x0 ≥ 1 mm and x0 ≤ −1 mm, each row on its own consistent: only the solver can tell.
    G = [[1.0, 0, 0], [1.0, 0, 0]]
    bad = _problem(np.eye(3), [1e-3, 2e-3, 0], np.zeros(3), G, [1e-3, -1.0], [1.0, -1e-3], *_wide(3, 1.0))
    good = _problem(np.eye(3), [1e-3, 2e-3, 0], np.zeros(3), G, [-1.0, -1.0], [1.0, 1.0], *_wide(3, 1.0))
    solver = PiqpSolver(3, 2)
    res = solver.solve(bad)
    assert res.status is QpStatus.INFEASIBLE
    assert np.array_equal(res.dq, np.zeros(3))
    # The same solver object solves the next (feasible) frame correctly.
    res = solver.solve(good)
    assert res.ok and np.allclose(res.dq, [1e-3, 2e-3, 0], atol=1e-12)


@pytest.mark.parametrize("where", ["J", "dpos", "G"])
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_inputs_are_invalid(where: str, value: float) -> None:
    args = dict(J=np.eye(3), dpos=np.array([1e-3, 0, 0]), W=np.zeros(3), G=np.ones((1, 3)), lo=[-1.0], hi=[1.0])
    arr = np.array(args[where], dtype=float)
    arr.flat[0] = value
    args[where] = arr
    prob = _problem(args["J"], args["dpos"], args["W"], args["G"], args["lo"], args["hi"], *_wide(3))
    res = _solve(prob)
    assert res.status is QpStatus.INVALID
    assert np.array_equal(res.dq, np.zeros(3))
    assert "non-finite" in res.message


def test_nan_bound_is_not_solved() -> None:
    prob = _problem(np.eye(3), [1e-3, 0, 0], np.zeros(3), np.ones((1, 3)), [np.nan], [1.0], *_wide(3))
    res = _solve(prob)
    assert not res.ok and np.array_equal(res.dq, np.zeros(3))


@pytest.mark.parametrize(("n", "k"), [(4, 1), (3, 2)])
def test_shape_mismatch_is_invalid(n: int, k: int) -> None:
    prob = _problem(np.eye(3), [1e-3, 0, 0], np.zeros(3), np.ones((1, 3)), [-1.0], [1.0], *_wide(3))
    res = PiqpSolver(n, k).solve(prob)
    assert res.status is QpStatus.INVALID
    assert res.dq.shape == (n,) and np.array_equal(res.dq, np.zeros(n))
    assert "shape" in res.message


# ---------------------------------------------------------------------------------------------
# Randomized problems against an exact active-set solve (and daqp)

N, K = 7, 13


def _random_problem(seed: int) -> QpProblem:
    """A well-posed QP at the controller's scale, built around a known feasible point ``x0``."""
    rng = np.random.default_rng(seed)
    t = int(rng.integers(3, 6))
    x0 = rng.uniform(-1e-3, 1e-3, N)
    G = rng.normal(size=(K, N))
    g0 = G @ x0
    lo = g0 - rng.uniform(1e-5, 2e-3, K)
    hi = g0 + rng.uniform(1e-5, 2e-3, K)
    x_lo = x0 - rng.uniform(1e-5, 2e-3, N)
    x_hi = x0 + rng.uniform(1e-5, 2e-3, N)
    J = rng.normal(size=(t, N)) * 0.5
    # The unconstrained optimum lies far outside the feasible set: constraints become active.
    dpos = J @ rng.normal(size=N) * 1e-2
    W = rng.uniform(1e-3, 1e-1, N)
    return QpProblem(J=J, dpos=dpos, W=W, G=G, lo=lo, hi=hi, x_lo=x_lo, x_hi=x_hi)


def _exact_active_set_solution(prob: QpProblem, dq_guess: np.ndarray) -> tuple[np.ndarray, int]:
    """Refine ``dq_guess``: take its active set, solve the equality-constrained KKT system exactly,
    and check the KKT conditions of the result (which then is the unique optimum, P ≻ 0)."""
    P, c, G, h_l, h_u, x_l, x_u = prob.scaled()
    A = np.vstack([G, np.eye(prob.n)])
    lo = np.concatenate([h_l, x_l])
    hi = np.concatenate([h_u, x_u])
    x = dq_guess * SCALE
    ax = A @ x
    tol = 1e-6  # mm
    upper = np.flatnonzero(ax >= hi - tol)
    lower = np.flatnonzero(ax <= lo + tol)
    idx = np.concatenate([upper, lower])
    sign = np.concatenate([np.ones(len(upper)), -np.ones(len(lower))])
    b = np.concatenate([hi[upper], lo[lower]])
    Aa = A[idx]
    m = len(idx)
    assert m <= prob.n, "degenerate active set"
    kkt = np.block([[P, Aa.T], [Aa, np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.concatenate([-c, b]))
    x_ex, mu = sol[: prob.n], sol[prob.n :]
    lam = sign * mu  # multipliers of "a·x ≤ hi" (upper) and "−a·x ≤ −lo" (lower)
    scale = max(1.0, float(np.max(np.abs(c))))
    # KKT: stationarity, primal feasibility, dual feasibility, complementarity (by construction).
    assert np.max(np.abs(P @ x_ex + c + Aa.T @ mu)) <= 1e-10 * scale
    assert np.all(A @ x_ex <= hi + 1e-9) and np.all(A @ x_ex >= lo - 1e-9)
    assert np.all(lam >= -1e-8 * scale), f"negative multiplier {lam.min()}"
    return x_ex / SCALE, m


@pytest.mark.parametrize("seed", range(40))
def test_random_problems_match_exact_kkt_solution(seed: int) -> None:
    prob = _random_problem(seed)
    res = _solve(prob)
    assert res.ok, res.message
    assert prob.max_violation(res.dq) <= 1e-9
    exact, n_active = _exact_active_set_solution(prob, res.dq)
    assert n_active >= 1
    f_ex = prob.objective(exact)
    assert abs(prob.objective(res.dq) - f_ex) <= 1e-9 * f_ex
    assert np.max(np.abs(res.dq - exact)) <= 1e-8


def test_random_problems_match_daqp() -> None:
    daqp = pytest.importorskip("daqp")
    for seed in range(40):
        prob = _random_problem(seed)
        res = _solve(prob)
        assert res.ok
        P, c, G, h_l, h_u, x_l, x_u = prob.scaled()
        # daqp: the first n entries of the bounds are simple bounds on x, then the rows of A.
        x, _fval, flag, _info = daqp.solve(
            np.ascontiguousarray(P),
            np.ascontiguousarray(c),
            np.ascontiguousarray(G),
            np.concatenate([x_u, h_u]),
            np.concatenate([x_l, h_l]),
            np.zeros(prob.n + prob.k, dtype=np.intc),
        )
        assert flag == 1, f"daqp exit flag {flag} on seed {seed}"
        ref = np.asarray(x) / SCALE
        assert prob.max_violation(ref) <= 1e-9
        f_ref = prob.objective(ref)
        assert abs(prob.objective(res.dq) - f_ref) <= 1e-9 * f_ref, seed
        assert np.max(np.abs(res.dq - ref)) <= 1e-8, seed


def test_solver_reuse_gives_the_same_answers_as_fresh_solvers() -> None:
    solver = PiqpSolver(N, K)
    probs = [_random_problem(s) for s in (100, 101, 102, 100)]
    answers = [solver.solve(p) for p in probs]
    for p, a in zip(probs, answers, strict=True):
        assert a.ok
        fresh = _solve(p)
        assert np.allclose(a.dq, fresh.dq, atol=1e-11, rtol=0)
