"""``kinematics.backbone``: the arc through the fitted tip, its Jacobians (finite differences), the
closest point of the tool's centre line to the RCM, and the switch from the shaft to the arc."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.control import dock
from workstation.kinematics import RobotModel, SnakePlant, load_default
from workstation.kinematics.backbone import arc_point, backbone_arc, body_points, tool_closest, tool_distance

H = 1e-7


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel(load_default())


@pytest.fixture(scope="module")
def entry() -> tuple[np.ndarray, np.ndarray]:
    from workstation.core import DEFAULT_ANATOMY

    hole = DEFAULT_ANATOMY.holes()[0]
    return np.asarray(hole.point_m), np.asarray(hole.axis)


def _q(robot: RobotModel, entry, insertion: float, cable: float) -> np.ndarray:
    r, n = entry
    q = dock(robot, r, n, insertion, rcm_on_snake_m=0.02).q
    q[6] = cable
    return q


@pytest.mark.parametrize("cable", [0.0, 1e-6, 0.002, 0.0045, 0.009])
def test_arc_ends_at_the_fitted_tip_tangent_to_the_shaft(robot: RobotModel, cable: float) -> None:
    g = backbone_arc(robot.snake, cable)
    x, z, _, _ = robot.snake.tip(cable)
    p1, _, _, _ = arc_point(g, 1.0)
    np.testing.assert_allclose(p1, (x, 0.0, z), atol=1e-15)
    p0, _, t0, _ = arc_point(g, 0.0)
    np.testing.assert_allclose(p0, 0.0, atol=1e-18)
    np.testing.assert_allclose(t0, (0.0, 0.0, 1.0))
    # The tangent is the derivative along the arc, of length ℓ.
    for f in (0.2, 0.7):
        a, _, t, _ = arc_point(g, f)
        b, _, _, _ = arc_point(g, f + H)
        c, _, _, _ = arc_point(g, f - H)
        np.testing.assert_allclose((b - c) / (2 * H), g.length_m * t, atol=1e-8)


@pytest.mark.parametrize("cable", [1e-5, 0.003, 0.0085])
def test_arc_cable_derivatives_match_finite_differences(robot: RobotModel, cable: float) -> None:
    g = backbone_arc(robot.snake, cable)
    gp, gm = backbone_arc(robot.snake, cable + H), backbone_arc(robot.snake, cable - H)
    assert g.dlength == pytest.approx((gp.length_m - gm.length_m) / (2 * H), rel=1e-6, abs=1e-9)
    assert g.dbend == pytest.approx((gp.bend_rad - gm.bend_rad) / (2 * H), rel=1e-6)
    for f in (0.3, 0.9):
        _, dp, _, dpf = arc_point(g, f)
        pp, _, tp, _ = arc_point(gp, f)
        pm, _, tm, _ = arc_point(gm, f)
        np.testing.assert_allclose(dp, (pp - pm) / (2 * H), atol=1e-7)
        np.testing.assert_allclose(dpf, (gp.length_m * tp - gm.length_m * tm) / (2 * H), atol=1e-6)


def test_arc_stays_near_the_physical_backbone(robot: RobotModel) -> None:
    """The model's arc against the plant's (not constant-curvature) backbone over its proximal third,
    where the RCM sits on the flexible part (measured: 0.06 / 0.12 / 0.22 / 0.50 mm at 3 / 4.5 / 6 / 9
    mm of cable): the model error the RCM distance carries there."""
    plant = SnakePlant()
    f = np.linspace(0.0, 1.0, 2001)
    for cable, bound in ((0.001, 2e-5), (0.003, 8e-5), (0.0045, 1.5e-4), (0.006, 2.5e-4), (0.009, 5.5e-4)):
        g = backbone_arc(robot.snake, cable)
        arc = np.array([arc_point(g, float(v))[0] for v in f])
        pts = plant.backbone(cable)[:10, :3, 3]  # base and the first 9 of 27 joints
        dev = [np.min(np.linalg.norm(arc - p, axis=1)) for p in pts]
        assert max(dev) < bound, (cable, max(dev))


def test_body_point_jacobians_match_finite_differences(robot: RobotModel, entry) -> None:
    q = _q(robot, entry, 0.03, 0.004)
    q[:6] += np.array([0.02, -0.03, 0.01, 0.04, -0.02, 0.3])
    fr = np.array([0.0, 0.25, 0.5, 1.0])
    bp = body_points(robot, robot.evaluate(q), fr)
    np.testing.assert_allclose(bp.p_m[-1], robot.evaluate(q).p_tip, atol=1e-15)
    J = np.empty_like(bp.J)
    for j in range(7):
        d = np.zeros(7)
        d[j] = H
        J[:, :, j] = (
            body_points(robot, robot.evaluate(q + d), fr).p_m - body_points(robot, robot.evaluate(q - d), fr).p_m
        ) / (2 * H)
    np.testing.assert_allclose(bp.J, J, atol=1e-7)


@pytest.mark.parametrize("cable", [0.0005, 0.004, 0.008])
@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.55])
def test_closest_point_on_the_arc_and_its_jacobians(robot: RobotModel, entry, cable: float, fraction: float) -> None:
    """The RCM 0.6 mm off the arc at ``fraction``: ``tool_closest`` finds that point, and ``J_c``, ``∂s/∂q``
    equal central differences of the point and its arc length as the robot moves (it slides)."""
    q = _q(robot, entry, 0.03, cable)
    st = robot.evaluate(q)
    g = backbone_arc(robot.snake, cable)
    p, _, t, _ = arc_point(g, fraction)
    R = st.arm.R
    side = np.cross(R @ t, R[:, 0] if abs(t[0]) < 0.9 else R[:, 2])
    r = st.p_snakebase + R @ p + 6e-4 * side / np.linalg.norm(side)
    tc = tool_closest(robot, st, r)
    assert tc.fraction == pytest.approx(fraction, abs=1e-9)
    assert np.linalg.norm(tc.closest.u) == pytest.approx(6e-4, rel=1e-9)
    assert float(tc.closest.u @ tc.tangent) == pytest.approx(0.0, abs=1e-15)
    assert tool_distance(robot, q, r) == pytest.approx(6e-4, rel=1e-9)
    Jc = np.empty((3, 7))
    ds = np.empty(7)
    for j in range(7):
        d = np.zeros(7)
        d[j] = H
        a = tool_closest(robot, robot.evaluate(q + d), r).closest
        b = tool_closest(robot, robot.evaluate(q - d), r).closest
        Jc[:, j] = (a.c - b.c) / (2 * H)
        ds[j] = (a.s - b.s) / (2 * H)
    np.testing.assert_allclose(tc.closest.J_c, Jc, atol=2e-7)
    np.testing.assert_allclose(tc.closest.ds_dq, ds, atol=2e-7)


def test_on_the_shaft_it_is_the_shaft_closest_point(robot: RobotModel, entry) -> None:
    r, _ = entry
    q = _q(robot, entry, 0.03, 0.004)
    st = robot.evaluate(q)
    tc = tool_closest(robot, st, r)
    ref = robot.closest_point(st, r)
    assert tc.fraction == 0.0
    np.testing.assert_array_equal(tc.closest.J_c, ref.J_c)
    np.testing.assert_array_equal(tc.tangent, st.axis)


def test_no_jump_where_the_point_moves_from_the_shaft_onto_the_arc(robot: RobotModel, entry) -> None:
    """Insertion through 0 (the RCM crossing the snake base): distance, point, tangent and the RCM rows'
    Jacobian ``(I − t tᵀ) J_c`` are continuous; only the sliding rate (∂s/∂q) may change slope."""
    r, _ = entry
    out = []
    for ins in np.linspace(-3e-4, 3e-4, 61):
        q = _q(robot, entry, float(ins), 0.004)
        q[:6] += np.array([0.0, 0.0, 0.0, 0.0, 1e-3, 0.0])  # off the axis a little: u ≠ 0
        tc = tool_closest(robot, robot.evaluate(q), r)
        t = tc.tangent
        P = np.eye(3) - np.outer(t, t)
        out.append((tc.closest.s, np.linalg.norm(tc.closest.u), tc.closest.c, t, P @ tc.closest.J_c))
    s = np.array([o[0] for o in out])
    L = robot.tool.shaft_len_m
    assert s.min() < L < s.max()
    k = int(np.flatnonzero(s > L)[0])  # the first sample on the arc
    for i in range(1, 5):
        pairs = zip(out[:-1], out[1:], strict=True)
        steps = [float(np.max(np.abs(np.asarray(b[i]) - np.asarray(a[i])))) for a, b in pairs]
        across = steps[k - 1]
        others = steps[: k - 1] + steps[k:]
        # The step across the crossing is no larger than the steps beside it: no jump.
        assert across <= 1.5 * max(others) + 1e-12, (i, across, max(others))
