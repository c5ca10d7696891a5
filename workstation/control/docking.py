"""Docking: a start configuration with the straight shaft through the entry (closed-form IK).

Given the entry point ``r`` (the screw hole's center, the RCM point), its unit axis ``n`` into
the body and an insertion depth ``d`` of straight shaft beyond the hole, we want the snake
straight (``q_sdm = 0``) and

    p_world_snakebase(θ) = r + d · n,      a(θ) = n          (a = shaft axis = flange z),

five conditions on six joints. The shaft lies on joint 6's axis, so the free roll about the
shaft (which sets the snake's bending plane) is θ_6 itself and θ_1..θ_5 are the same for
every roll: the flange pose ``(R, p)`` with ``z = n``, ``p = r + d n − (L_au + L_shaft) n`` and any
x axis gives θ_1..θ_5 by the UR5's closed form (``ur5.inverse``, 8 branches), and θ_6 = 0 (the
roll farthest from joint 6's limits). A branch counts only if its residual is below ``tol_m``
(one Gauss-Newton polish with the analytic Jacobian if the closed form falls short). Among
them the best keeps away from the wrist and elbow singularities and from the joint limits
(``score``); equal scores (the elbow and wrist flips mirror |sin θ_3| and |sin θ_5|) go to
the higher elbow (elbow up: the forearm away from the patient below), then to θ_5 > 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workstation.control.entry import checked_entry
from workstation.core import FloatArray
from workstation.kinematics import RobotModel, ur5

#: Scores this close count as equal (then the branch preference decides).
_TIE = 1e-9


class DockingError(ValueError):
    """The arm cannot put the shaft through the entry as asked."""


@dataclass(frozen=True, slots=True)
class DockResult:
    """A docked configuration.

    Attributes:
        q: configuration, 6 joints [rad] + cable 0 [m]. Shape (7,).
        position_error_m: |p_snakebase − (r + d n)|.
        axis_error_rad: angle between the shaft axis and n.
        score: the selection score (larger is better; min of |sin θ5|, |sin θ3| and limit margins).
    """

    q: FloatArray
    position_error_m: float
    axis_error_rad: float
    score: float


def _residual(robot: RobotModel, theta: FloatArray, goal: FloatArray, n: FloatArray) -> FloatArray:
    """``[p_snakebase − goal; 0.1 (a − n)]`` [m]: 1 mrad of tilt weighs like 0.1 mm of offset. Shape (6,)."""
    arm = ur5.axes_and_flange(theta)
    a = arm.R[:, 2]
    p_b = arm.p + robot.tool.flange_to_snakebase_m * a
    return np.concatenate([p_b - goal, 0.1 * (a - n)])


def _polish(robot: RobotModel, theta: FloatArray, goal: FloatArray, n: FloatArray) -> FloatArray:
    """One Gauss-Newton step on θ_1..θ_5 (θ_6 fixed) with the analytic Jacobian of ``_residual``.

    ``∂p_b/∂θ_i = z_i × (p_b − o_i)``, ``∂a/∂θ_i = z_i × a`` (joint i's axis ``z_i`` through ``o_i``).
    """
    arm = ur5.axes_and_flange(theta)
    a = arm.R[:, 2]
    p_b = arm.p + robot.tool.flange_to_snakebase_m * a
    J = np.vstack([arm.point_jacobian(p_b), 0.1 * np.cross(arm.z, a).T])[:, :5]
    step = np.linalg.lstsq(J, -_residual(robot, theta, goal, n), rcond=None)[0]
    out = theta.copy()
    out[:5] += step
    return out


def _score(theta: FloatArray) -> float:
    margin = float(np.min(np.minimum(theta - ur5.Q_MIN_RAD, ur5.Q_MAX_RAD - theta)))
    return min(abs(math.sin(theta[4])), abs(math.sin(theta[2])), margin)


def _errors(robot: RobotModel, theta: FloatArray, goal: FloatArray, n: FloatArray) -> tuple[float, float]:
    """``(position error [m], axis error [rad])`` of a candidate; the angle as ``atan2(|a × n|, a · n)``
    (``acos`` of a dot product this close to 1 cannot resolve less than 1.5e-8 rad)."""
    res = _residual(robot, theta, goal, n)
    a = ur5.axes_and_flange(theta).R[:, 2]
    return float(np.linalg.norm(res[:3])), math.atan2(float(np.linalg.norm(np.cross(a, n))), float(a @ n))


def _flange_pose(flange_m: FloatArray, n: FloatArray) -> FloatArray:
    """``T_world_flange`` with z along ``n`` at ``flange_m`` (x: any unit vector ⟂ n). Shape (4, 4)."""
    i = int(np.argmin(np.abs(n)))
    x = np.zeros(3)
    x[i] = 1.0
    x -= (x @ n) * n
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0] = x
    T[:3, 1] = np.cross(n, x)
    T[:3, 2] = n
    T[:3, 3] = flange_m
    return T


def dock(
    robot: RobotModel,
    entry_point_m: FloatArray,
    entry_axis: FloatArray,
    insertion_m: float,
    tol_m: float = 1e-9,
    rcm_on_snake_m: float = 0.0,
) -> DockResult:
    """Docked configuration for an entry; raises ``DockingError`` with the reason if none.

    Args:
        robot: the coupled robot (its tool geometry sets where the snake base is).
        entry_point_m: screw-hole center in the world [m]. Shape (3,).
        entry_axis: axis into the body (normalized here). Shape (3,).
        insertion_m: straight shaft beyond the hole [m]; down to ``−rcm_on_snake_m`` with the RCM
            allowed onto the flexible part (the snake base that far before the hole, the straight
            snake through it).
        tol_m: accepted residual [m] (and ``tol_m / 0.1`` rad of axis error).
        rcm_on_snake_m: ``ControllerSettings.rcm_on_snake_m``.
    """
    r, n = checked_entry(entry_point_m, entry_axis, DockingError, "entry point", "entry axis")
    tool = robot.tool
    lo_ins = tool.shaft_margin_m if rcm_on_snake_m == 0.0 else -rcm_on_snake_m
    hi_ins = tool.shaft_len_m - tool.shaft_margin_m
    if not (math.isfinite(insertion_m) and lo_ins <= insertion_m <= hi_ins):
        raise DockingError(
            f"insertion {insertion_m} m is outside the straight shaft's usable range [{lo_ins:.3f}, {hi_ins:.3f}] m"
        )
    goal = r + insertion_m * n
    flange = goal - tool.flange_to_snakebase_m * n
    # The UR5 reaches ~0.85 m from the shoulder; say so plainly before trying.
    shoulder = np.array([0.0, 0.0, ur5.D_M[0]])
    reach = float(np.linalg.norm(flange - shoulder))
    if reach > 0.95:
        raise DockingError(
            f"the flange would have to be {reach:.3f} m from the UR5 shoulder (reach ≈ 0.85 m): "
            f"entry {np.round(r, 3).tolist()} with axis {np.round(n, 3).tolist()} is out of reach"
        )
    best: DockResult | None = None
    best_key: tuple[float, float, int] | None = None
    for sol in ur5.inverse(_flange_pose(flange, n)):
        theta = sol.q.copy()
        theta[5] = 0.0  # the roll: θ_1..θ_5 do not depend on it
        pos_err, ax_err = _errors(robot, theta, goal, n)
        if pos_err > 0.1 * tol_m or ax_err > 0.1 * tol_m / 0.1:
            theta = _polish(robot, theta, goal, n)
            pos_err, ax_err = _errors(robot, theta, goal, n)
        if pos_err > tol_m or ax_err > tol_m / 0.1:
            continue
        score = _score(theta)
        elbow_z = float(ur5.axes_and_flange(theta).o[2, 2])  # height of joint 3 (frame 2's origin) [m]
        key = (score, elbow_z, int(theta[4] > 0))
        if best_key is None or key[0] > best_key[0] + _TIE or (key[0] >= best_key[0] - _TIE and key[1:] > best_key[1:]):
            best = DockResult(np.append(theta, 0.0), pos_err, ax_err, score)
            best_key = key
    if best is None:
        raise DockingError(
            f"no UR5 configuration puts the shaft through entry {np.round(r, 4).tolist()} along "
            f"{np.round(n, 3).tolist()} with {insertion_m * 1000:.1f} mm inserted (flange "
            f"{reach:.3f} m from the shoulder)"
        )
    if best.score < 0.05:
        raise DockingError(
            f"the only docked configurations for entry {np.round(r, 4).tolist()} are at a wrist/elbow "
            f"singularity or a joint limit (score {best.score:.3f})"
        )
    return best
