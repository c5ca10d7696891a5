"""The QP's constraints: fixed shapes, the bounds their docstrings state, and Δq = 0 always feasible."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.control.constraints import (
    EntryCone,
    PositionLimits,
    RcmPolygon,
    ShaftRange,
    StepContext,
    TipSpeed,
    VelocityLimits,
)
from workstation.control.constraints.rcm import (
    LINEARIZATION_MARGIN,
    RECOVERY_PER_STEP,
    perpendicular_basis,
    reference_direction,
)
from workstation.control.constraints.tip_speed import LINEARIZATION_MARGIN as TIP_MARGIN
from workstation.control.controller import Controller
from workstation.kinematics import ur5
from workstation.kinematics.coupled import ToolGeometry

TOOL = ToolGeometry()
Q_MIN = np.append(ur5.Q_MIN_RAD, 0.0)
Q_MAX = np.append(ur5.Q_MAX_RAD, 0.009)
DT = 0.008
#: The most a constraint may demand of a state that is already outside it, per step [m]:
#: 1 % of ε = 1 mm for the RCM polygon, 1 µm for the shaft range.
RECOVERY_M = RECOVERY_PER_STEP * 1e-3 + 1e-15


def make_ctx(seed, q, rcm=None, q_start=None, tip_start=None, dt=DT, entry_axis=None) -> StepContext:
    robot = seed.robot
    q = np.asarray(q, dtype=float)
    st_ = robot.evaluate(q)
    r = seed.r if rcm is None else np.asarray(rcm, dtype=float)
    return StepContext(
        q=q,
        q_start=q if q_start is None else np.asarray(q_start, dtype=float),
        tip_start_m=st_.p_tip if tip_start is None else np.asarray(tip_start, dtype=float),
        dt_s=dt,
        state=st_,
        closest=robot.closest_point(st_, r),
        rcm_m=r,
        entry_axis=seed.n if entry_axis is None else entry_axis,
        E=perpendicular_basis(st_.axis, reference_direction(seed.n if entry_axis is None else entry_axis)),
    )


def row_constraints() -> list:
    return [
        RcmPolygon(1e-3, 3),
        RcmPolygon(1e-3, 8),
        RcmPolygon(1e-3, 15),
        RcmPolygon(1e-3, 16),
        ShaftRange(TOOL.shaft_len_m, TOOL.shaft_margin_m),
        EntryCone(math.radians(45)),
        TipSpeed(0.02),
    ]


def _perp(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


# A state near the docked pose: joints within ±0.1 rad, the cable slightly beyond its range at
# times, the RCM point a few mm off, the tip moved from the period's start, various periods.
state_strategy = st.fixed_dictionaries(
    {
        "dq": st.tuples(*(st.floats(-0.1, 0.1) for _ in range(6)), st.floats(-0.001, 0.010)),
        "rcm_off": st.tuples(*(st.floats(-5e-3, 5e-3) for _ in range(3))),
        "tip_off": st.tuples(*(st.floats(-1e-3, 1e-3) for _ in range(3))),
        "used": st.tuples(*(st.floats(-1.0, 1.0) for _ in range(7))),
        "dt": st.floats(1e-3, 0.05),
    }
)


def _ctx_from(seed, s: dict) -> StepContext:
    q = seed.q + np.array(s["dq"])
    q[6] = s["dq"][6]  # docked cable is 0: the drawn value is the cable itself
    qd = np.append(np.ones(6), 0.005)
    q_start = q - np.array(s["used"]) * qd * s["dt"]  # within the period's velocity budget
    tip_start = seed.robot.evaluate(q).p_tip - np.array(s["tip_off"])
    return make_ctx(seed, q, rcm=seed.r + np.array(s["rcm_off"]), q_start=q_start, tip_start=tip_start, dt=s["dt"])


@settings(max_examples=60, deadline=None)
@given(s=state_strategy)
def test_shapes_fixed_and_zero_step_feasible(seed, s: dict) -> None:
    ctx = _ctx_from(seed, s)
    for c in row_constraints():
        rows = c.rows(ctx)
        assert rows.G.shape == (c.n_rows, 7), c.name
        assert rows.lo.shape == (c.n_rows,) and rows.hi.shape == (c.n_rows,), c.name
        assert np.all(np.isfinite(rows.G)), c.name
        assert not np.any(np.isnan(rows.lo)) and not np.any(np.isnan(rows.hi)), c.name
        # A constraint never demands a jump: Δq = 0 satisfies every row, except that a state
        # already outside the RCM polygon or the shaft range must creep back by ≤ RECOVERY_M.
        assert np.all(rows.lo <= RECOVERY_M) and np.all(rows.hi >= -RECOVERY_M), (c.name, rows.lo, rows.hi)
    for b in (PositionLimits(Q_MIN, Q_MAX), VelocityLimits(np.append(np.ones(6), 0.005))):
        box = b.box(ctx)
        assert box.lo.shape == (7,) and box.hi.shape == (7,)
        assert np.all(box.lo <= 1e-15) and np.all(box.hi >= -1e-15), (b.name, box.lo, box.hi)


@settings(max_examples=40, deadline=None)
@given(s=state_strategy)
def test_controller_problem_admits_zero_step(seed, s: dict) -> None:
    ctrl = Controller(seed.robot, seed.r, seed.n, seed.settings)
    ctx = _ctx_from(seed, s)
    prob, _ = ctrl.build(ctx.q, ctx.q_start, ctx.tip_start_m, ctx.state.p_tip, ctx.dt_s)
    assert prob.G.shape == (ctrl.n_rows, 7)
    assert prob.max_violation(np.zeros(7)) <= RECOVERY_M


# ---------------------------------------------------------------------------------------------
# RCM polygon


@pytest.mark.parametrize("m", [3, 4, 5, 8, 15, 16, 64])
def test_polygon_is_inscribed_in_the_eps_circle(seed, m: int) -> None:
    eps = 1e-3
    rc = RcmPolygon(eps, m)
    # Inscribed in the circle of radius (1 − margin) ε: the margin absorbs the linearization error.
    inner = (1 - LINEARIZATION_MARGIN) * eps
    assert rc.apothem_m == pytest.approx(inner * math.cos(math.pi / m), rel=1e-15)
    a = seed.robot.evaluate(seed.q).axis
    V = rc.normals(perpendicular_basis(a, reference_direction(seed.n)))
    assert V.shape == (rc.n_rows, 3)
    assert np.allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-15)
    assert np.allclose(V @ a, 0.0, atol=1e-15)
    full = np.vstack([V, -V]) if m % 2 == 0 else V
    assert len(full) == m
    e1, e2 = V[0], np.cross(a, V[0])
    ang = np.sort(np.mod(np.arctan2(full @ e2, full @ e1), 2 * math.pi))
    assert np.allclose(np.diff(np.append(ang, ang[0] + 2 * math.pi)), 2 * math.pi / m, atol=1e-12)
    # Vertices: intersections of neighbouring edges v·x = apothem, in the (e1, e2) plane.
    normals2 = np.column_stack([np.cos(ang), np.sin(ang)])
    for i in range(m):
        A = np.vstack([normals2[i], normals2[(i + 1) % m]])
        vert = np.linalg.solve(A, np.full(2, rc.apothem_m))
        assert np.linalg.norm(vert) == pytest.approx(inner, rel=1e-12)
        assert np.all(normals2 @ vert <= rc.apothem_m * (1 + 1e-12))


@settings(max_examples=60, deadline=None)
@given(phi=st.floats(0, 2 * math.pi), m=st.sampled_from([3, 5, 8, 16, 17]))
def test_polygon_rows_keep_the_linearized_point_within_eps(seed, phi: float, m: int) -> None:
    eps = 1e-3
    rc = RcmPolygon(eps, m)
    ctx = make_ctx(seed, seed.q)
    rows = rc.rows(ctx)
    V = rc.normals(ctx.E)
    assert np.allclose(rows.G, V @ ctx.closest.J_c, atol=1e-15)
    e1, e2 = _perp(ctx.state.axis)

    def feasible(delta: np.ndarray) -> bool:
        # Rows read V · (J_c Δq) within [lo, hi]; δ = J_c Δq is the linearized motion of c.
        g = V @ delta
        return bool(np.all(g <= rows.hi) and np.all(g >= rows.lo))

    direction = math.cos(phi) * e1 + math.sin(phi) * e2
    u = ctx.closest.u  # ~0 when docked
    assert np.linalg.norm(u) < 1e-12
    # The new offset of c from r is δ − u; inside the apothem: always feasible; beyond ε: never.
    assert feasible(u + 0.999999 * rc.apothem_m * direction)
    assert not feasible(u + 1.000001 * eps * direction)
    # Sliding along the shaft axis is not restricted by the polygon.
    assert feasible(u + 0.05 * ctx.state.axis + 0.5 * rc.apothem_m * direction)


@pytest.mark.parametrize("m", [7, 8, 15, 16])
def test_state_outside_polygon_must_creep_back_without_a_jump(seed, m: int) -> None:
    eps = 1e-3
    rc = RcmPolygon(eps, m)
    st0 = seed.robot.evaluate(seed.q)
    c = seed.robot.closest_point(st0, seed.r).c
    e1, _ = _perp(st0.axis)
    ctx = make_ctx(seed, seed.q, rcm=c + 2 * eps * e1)  # the shaft is 2 ε away from the RCM point
    assert ctx.closest.distance_m == pytest.approx(2 * eps, rel=1e-9)
    rows = rc.rows(ctx)
    V = rc.normals(ctx.E)
    u = ctx.closest.u

    def feasible(delta: np.ndarray) -> bool:
        g = V @ delta
        return bool(np.all(g <= rows.hi + 1e-15) and np.all(g >= rows.lo - 1e-15))

    assert not feasible(np.zeros(3))  # standing still outside is not accepted...
    assert feasible(0.02 * u)  # ...but 2 % of the way back (40 µm) is, not a jump
    assert feasible(u)  # moving back onto the RCM point
    assert not feasible(-0.1 * u)  # moving further away
    # The demanded recovery is at most RECOVERY_PER_STEP · ε along the worst normal.
    assert np.all(rows.lo <= RECOVERY_M) and np.all(rows.hi >= -RECOVERY_M)


@pytest.mark.parametrize("m", [3, 5, 15, 63])
def test_odd_polygon_uses_one_sided_rows(seed, m: int) -> None:
    rc = RcmPolygon(1e-3, m)
    assert rc.n_rows == m
    rows = rc.rows(make_ctx(seed, seed.q))
    assert np.all(rows.lo == -np.inf)
    assert np.all(np.isfinite(rows.hi))
    assert np.allclose(rows.hi, rc.apothem_m, atol=1e-12)


@pytest.mark.parametrize("m", [4, 16, 64])
def test_even_polygon_pairs_opposite_normals_in_two_sided_rows(seed, m: int) -> None:
    rc = RcmPolygon(1e-3, m)
    assert rc.n_rows == m // 2
    rows = rc.rows(make_ctx(seed, seed.q))
    assert np.allclose(rows.hi, rc.apothem_m, atol=1e-12)
    assert np.allclose(rows.lo, -rc.apothem_m, atol=1e-12)


@pytest.mark.parametrize(
    ("eps", "sides"), [(0.0, 16), (-1e-3, 16), (math.nan, 16), (math.inf, 16), (1e-3, 2), (1e-3, 65), (1e-3, 8.0)]
)
def test_rcm_polygon_rejects_bad_arguments(eps: float, sides) -> None:
    with pytest.raises(ValueError):
        RcmPolygon(eps, sides)


# ---------------------------------------------------------------------------------------------
# Shaft range and entry cone


def _fd(f, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = []
    for i in range(7):
        d = np.zeros(7)
        d[i] = h * (0.01 if i == 6 else 1.0)
        out.append((f(q + d) - f(q - d)) / (2 * d[i]))
    return np.array(out)


def test_shaft_range_bounds(seed) -> None:
    sr = ShaftRange(TOOL.shaft_len_m, TOOL.shaft_margin_m)
    ctx = make_ctx(seed, seed.q)
    st0 = ctx.state
    s = float((seed.r - st0.p_shaft_start) @ st0.axis)
    assert s == pytest.approx(TOOL.shaft_len_m - seed.insertion_m, abs=1e-12)
    rows = sr.rows(ctx)
    assert rows.lo[0] == pytest.approx(TOOL.shaft_margin_m - s, abs=1e-15)
    assert rows.hi[0] == pytest.approx(TOOL.shaft_len_m - TOOL.shaft_margin_m - s, abs=1e-15)

    def s_of(q: np.ndarray) -> float:
        x = seed.robot.evaluate(q)
        return float((seed.r - x.p_shaft_start) @ x.axis)

    assert np.allclose(rows.G[0], _fd(s_of, seed.q), atol=1e-7)
    # RCM point beyond the snake-side end of the shaft: no further, and creep back by 1 µm.
    s_beyond = TOOL.shaft_len_m - 0.5 * TOOL.shaft_margin_m
    beyond = make_ctx(seed, seed.q, rcm=st0.p_shaft_start + s_beyond * st0.axis)
    rows = sr.rows(beyond)
    assert rows.hi[0] == -1e-6 and rows.lo[0] == pytest.approx(TOOL.shaft_margin_m - s_beyond, abs=1e-12)
    before = make_ctx(seed, seed.q, rcm=st0.p_shaft_start + 0.001 * st0.axis)
    rows = sr.rows(before)
    assert rows.lo[0] == 1e-6 and rows.hi[0] > 0


@pytest.mark.parametrize(("length", "margin"), [(0.08, -0.001), (0.08, 0.04), (0.08, 0.05)])
def test_shaft_range_rejects_bad_arguments(length: float, margin: float) -> None:
    with pytest.raises(ValueError):
        ShaftRange(length, margin)


def test_entry_cone_bounds(seed) -> None:
    theta = math.radians(30)
    ec = EntryCone(theta)
    ctx = make_ctx(seed, seed.q)
    rows = ec.rows(ctx)
    n = seed.n
    assert rows.lo[0] == pytest.approx(math.cos(theta) - float(n @ ctx.state.axis), abs=1e-15)
    assert rows.lo[0] == pytest.approx(math.cos(theta) - 1.0, abs=1e-12)  # docked: the shaft is along n
    assert rows.hi[0] == np.inf
    assert np.allclose(rows.G[0], _fd(lambda q: float(n @ seed.robot.evaluate(q).axis), seed.q), atol=1e-7)
    # An entry axis 40° away from the shaft: beyond the cone, relaxed to "tilt no further".
    a = ctx.state.axis
    e1, _ = _perp(a)
    tilted = math.cos(math.radians(40)) * a + math.sin(math.radians(40)) * e1
    rows = ec.rows(make_ctx(seed, seed.q, entry_axis=tilted))
    assert rows.lo[0] == 0.0


@pytest.mark.parametrize("tilt", [0.0, -0.1, math.pi / 2, 2.0, math.nan])
def test_entry_cone_rejects_bad_arguments(tilt: float) -> None:
    with pytest.raises(ValueError):
        EntryCone(tilt)


# ---------------------------------------------------------------------------------------------
# Tip speed, position and velocity limits


def test_tip_speed_bounds(seed) -> None:
    v, dt = 0.02, 0.01
    ts = TipSpeed(v)
    b = (1 - TIP_MARGIN) * v * dt / math.sqrt(3)
    p = seed.robot.evaluate(seed.q).p_tip
    rows = ts.rows(make_ctx(seed, seed.q, dt=dt))
    assert np.allclose(rows.hi, b, rtol=1e-15) and np.allclose(rows.lo, -b, rtol=1e-15)
    assert np.array_equal(rows.G, seed.robot.evaluate(seed.q).J_tip)
    # Moved 0.5 b in x and 2 b in −y since the period's start: the y budget is used up.
    rows = ts.rows(make_ctx(seed, seed.q, dt=dt, tip_start=p - np.array([0.5 * b, -2 * b, 0.0])))
    # (the relaxed lower y bound is exactly 0: no demand to move back)
    assert rows.hi == pytest.approx([0.5 * b, 3 * b, b], rel=1e-9)
    assert rows.lo == pytest.approx([-1.5 * b, 0.0, -b], rel=1e-9, abs=1e-18)


@settings(max_examples=40, deadline=None)
@given(direction=st.tuples(*(st.floats(-1, 1) for _ in range(3))).filter(lambda t: sum(x * x for x in t) > 1e-3))
def test_tip_speed_rows_follow_the_target_direction_and_stay_inside_the_ball(seed, direction) -> None:
    v, dt = 0.02, 0.01
    ts = TipSpeed(v)
    p = seed.robot.evaluate(seed.q).p_tip
    d = np.array(direction) / np.linalg.norm(direction)
    ctx = make_ctx(seed, seed.q, dt=dt)._replace(target_m=p + 0.01 * d)
    U, b = ts.frame(ctx)
    assert np.allclose(U @ U.T, np.eye(3), atol=1e-12) and np.allclose(U[0], d, atol=1e-12)
    v_dt = (1 - TIP_MARGIN) * v * dt
    assert b == pytest.approx([v_dt, 0.1 * v_dt, 0.1 * v_dt], rel=1e-12)
    # Along the target the tip may use 99 % of the limit; every corner of the box is inside the ball.
    assert float(np.linalg.norm(b)) < v * dt
    rows = ts.rows(ctx)
    assert np.allclose(rows.G, U @ seed.robot.evaluate(seed.q).J_tip, atol=1e-15)
    assert np.allclose(rows.hi, b) and np.allclose(rows.lo, -b)


@pytest.mark.parametrize("v", [0.0, -0.01, math.nan, math.inf])
def test_tip_speed_rejects_bad_arguments(v: float) -> None:
    with pytest.raises(ValueError):
        TipSpeed(v)


def test_position_limits_box(seed) -> None:
    pl = PositionLimits(Q_MIN, Q_MAX)
    q = seed.q
    box = pl.box(make_ctx(seed, q))
    assert np.allclose(box.lo, Q_MIN - q, rtol=1e-15) and np.allclose(box.hi, Q_MAX - q, rtol=1e-15)
    assert box.lo[6] == 0.0 and box.hi[6] == 0.009  # docked straight: the cable can only pull
    q_out = q.copy()
    q_out[6] = 0.0095  # beyond the cable range: may not pull further, may release
    box = pl.box(make_ctx(seed, q_out))
    assert box.hi[6] == 0.0 and box.lo[6] == pytest.approx(-0.0095)
    q_out[6] = -0.001
    box = pl.box(make_ctx(seed, q_out))
    assert box.lo[6] == 0.0 and box.hi[6] == pytest.approx(0.010)


@pytest.mark.parametrize(
    ("lo", "hi"),
    [
        (np.zeros(6), np.ones(6)),
        (np.zeros(7), np.zeros(7)),
        (np.ones(7), np.zeros(7)),
        (np.append(np.zeros(6), np.nan), np.ones(7)),
    ],
)
def test_position_limits_reject_bad_arguments(lo: np.ndarray, hi: np.ndarray) -> None:
    with pytest.raises(ValueError):
        PositionLimits(lo, hi)


def test_velocity_limits_box(seed) -> None:
    qd = np.append(np.full(6, 1.0), 0.005)
    vl = VelocityLimits(qd)
    dt = 0.008
    used = np.array([0.004, -0.002, 0.0, 0.008, -0.008, 0.001, 1e-5])
    box = vl.box(make_ctx(seed, seed.q, q_start=seed.q - used, dt=dt))
    assert np.allclose(box.lo, -qd * dt - used, rtol=1e-12, atol=1e-15)
    assert np.allclose(box.hi, qd * dt - used, rtol=1e-12, atol=1e-15)
    assert box.hi[3] == pytest.approx(0.0, abs=1e-15)  # joint 4's budget used up in +


@pytest.mark.parametrize(
    "qd", [np.ones(6), np.append(np.ones(6), 0.0), np.append(np.ones(6), -1.0), np.append(np.ones(6), np.inf)]
)
def test_velocity_limits_reject_bad_arguments(qd: np.ndarray) -> None:
    with pytest.raises(ValueError):
        VelocityLimits(qd)
