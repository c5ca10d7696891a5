"""The pivot calibration's least squares: exact on exact poses, small error with noise, refused when
the poses do not fix a point."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.control import PivotError, calibrated_tool, fit_pivot, fit_pivot_q, pivot_axes
from workstation.kinematics import RobotModel, load_default, ur5
from workstation.kinematics.coupled import ToolGeometry
from workstation.kinematics.world import rotation_from_rotvec_deg

P_FLANGE = np.array([0.0012, -0.0007, 0.352])
P_WORLD = np.array([0.45, 0.10, 0.09])


def _poses(rotvecs_deg: list[tuple[float, float, float]], noise_m: float = 0.0, seed: int = 0):
    """Flange poses pivoting about ``P_WORLD`` with ``P_FLANGE`` on it: ``t = p_w − R p_f`` (+ noise)."""
    rng = np.random.default_rng(seed)
    base = rotation_from_rotvec_deg((180.0, 0.0, 0.0))
    R = np.array([rotation_from_rotvec_deg(w) @ base for w in rotvecs_deg])
    t = P_WORLD - R @ P_FLANGE + rng.normal(0.0, noise_m, (len(R), 3))
    return R, t


TWO_AXES = [(0, 0, 0), (15, 0, 0), (-15, 0, 0), (0, 15, 0), (0, -15, 0), (10, 10, 0), (-10, 10, 0), (0, 0, 20)]


def test_exact_poses_give_the_point_exactly() -> None:
    fit = fit_pivot(*_poses(TWO_AXES))
    np.testing.assert_allclose(fit.p_flange_m, P_FLANGE, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.p_world_m, P_WORLD, rtol=0, atol=1e-12)
    assert fit.residual_max_m < 1e-12 and fit.poses == len(TWO_AXES) and fit.condition < 100


def test_noisy_poses_give_a_small_error_and_a_residual_of_the_noise() -> None:
    noise = 50e-6
    errs = []
    for seed in range(20):
        fit = fit_pivot(*_poses(TWO_AXES, noise, seed))
        errs.append(np.linalg.norm(fit.p_world_m - P_WORLD))
        assert 0.5 * noise < fit.residual_rms_m < 3.0 * noise  # |3-D noise| ≈ √3 σ, less the fit's share
    # Tilts of 10–20° amplify the noise along the shaft (≈ 1 / sin θ): 2.6 σ median, 4.8 σ worst here.
    assert float(np.median(errs)) < 4 * noise and max(errs) < 8 * noise


def test_tilts_about_one_axis_only_are_refused() -> None:
    one_axis = [(a, 0.0, 0.0) for a in (-20, -10, 0, 10, 20)]
    with pytest.raises(PivotError, match="two directions"):
        fit_pivot(*_poses(one_axis))
    with pytest.raises(PivotError, match="two directions"):  # a tilt too small to tell is as bad
        fit_pivot(*_poses([(a, 1e-4, 0.0) for a in (-20, 0, 20)]))
    with pytest.raises(PivotError, match="at least 3"):
        fit_pivot(*_poses(TWO_AXES[:2]))
    R, t = _poses(TWO_AXES)
    t[2, 0] = np.nan
    with pytest.raises(PivotError, match="finite"):
        fit_pivot(R, t)


def test_pivot_axes_tilt_evenly_about_the_axis() -> None:
    n = np.array([0.2, -0.3, -0.9])
    n /= np.linalg.norm(n)
    axes = pivot_axes(n, 20.0, 6)
    assert axes.shape == (6, 3)
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.degrees(np.arccos(axes @ n)), 20.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(axes.mean(axis=0), np.cos(np.radians(20.0)) * n, rtol=0, atol=1e-12)


def test_the_calibrated_tool_puts_the_models_shaft_through_the_pivot() -> None:
    """Joints of a model whose tool sits 1 mm beside the nominal: the fit on the nominal model's
    flange poses finds the offset, and the calibrated tool's shaft passes through the pivot point."""
    robot = RobotModel(load_default())
    true_tool = ToolGeometry(mount_offset_m=(0.001, -0.0005, 0.0002))
    truth = RobotModel(robot.snake, true_tool)
    q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0, 0.0])
    n0 = truth.state(q0).axis
    hole = truth.state(q0).p_snakebase - 0.04 * n0

    def pivoted(a: np.ndarray) -> np.ndarray:
        """Gauss-Newton on θ1..θ5: the true shaft along ``a`` with its snake base 40 mm beyond the hole."""
        q = q0.copy()
        for _ in range(30):
            st = truth.state(q)
            r = np.concatenate([st.p_snakebase - hole - 0.04 * a, 0.1 * (st.axis - a)])
            J = np.empty((6, 5))
            for j in range(5):
                qp = q.copy()
                qp[j] += 1e-7
                sp = truth.state(qp)
                J[:, j] = (np.concatenate([sp.p_snakebase - hole - 0.04 * a, 0.1 * (sp.axis - a)]) - r) / 1e-7
            q[:5] -= np.linalg.lstsq(J, r, rcond=None)[0]
        return q

    qs_a = np.array([q0, *(pivoted(a) for a in pivot_axes(n0, 15.0, 6))])
    fit = fit_pivot_q(qs_a)
    depth = robot.tool.flange_to_snakebase_m - 0.04
    cal = RobotModel(robot.snake, calibrated_tool(robot.tool, fit, depth))
    for q in qs_a:
        assert cal.rcm_distance(q, fit.p_world_m) < 1e-6  # the calibrated model pivots about the fit
        assert truth.rcm_distance(q, hole) < 1e-9  # the poses do pivot about the hole
    np.testing.assert_allclose(fit.p_world_m, hole, rtol=0, atol=1e-6)
    assert robot.rcm_distance(q0, hole) > 0.9e-3  # the nominal model misses the hole by the offset
    _, p = ur5.flange_poses(qs_a[:, :6])
    assert p.shape == (len(qs_a), 3)
