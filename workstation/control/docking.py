"""Docking: a start configuration with the straight shaft through the entry (numeric IK).

Given the entry point ``r`` (the screw hole's center, the RCM point), its unit axis ``n`` into
the body and an insertion depth ``d`` of straight shaft beyond the hole, we want the snake
straight (``q_sdm = 0``) and

    p_world_snakebase(θ) = r + d · n,      a(θ) = n          (a = shaft axis = flange z),

five conditions on six joints; the roll about the shaft stays free and is chosen by the posture
preference. Solved by bounded nonlinear least squares (scipy) from several seeds covering the
UR5's shoulder / elbow / wrist branches; a solution counts only if its residual is below
``tol_m`` after a final solve without the posture term. Among those, the best keeps away from
the wrist and elbow singularities and from the joint limits.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from workstation.control.entry import checked_entry
from workstation.core import FloatArray
from workstation.kinematics import RobotModel, ur5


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
    arm = ur5.axes_and_flange(theta)
    a = arm.R[:, 2]
    p_b = arm.p + robot.tool.flange_to_snakebase_m * a
    # Axis error scaled by 0.1 m so 1 mrad of tilt weighs like 0.1 mm of offset.
    return np.concatenate([p_b - goal, 0.1 * (a - n)])


def _score(theta: FloatArray) -> float:
    margin = float(np.min(np.minimum(theta - ur5.Q_MIN_RAD, ur5.Q_MAX_RAD - theta)))
    return min(abs(math.sin(theta[4])), abs(math.sin(theta[2])), margin)


def dock(
    robot: RobotModel,
    entry_point_m: FloatArray,
    entry_axis: FloatArray,
    insertion_m: float,
    tol_m: float = 1e-9,
) -> DockResult:
    """Docked configuration for an entry; raises ``DockingError`` with the reason if none.

    Args:
        robot: the coupled robot (its tool geometry sets where the snake base is).
        entry_point_m: screw-hole center in the world [m]. Shape (3,).
        entry_axis: axis into the body (normalized here). Shape (3,).
        insertion_m: straight shaft beyond the hole [m].
        tol_m: accepted residual [m].
    """
    r, n = checked_entry(entry_point_m, entry_axis, DockingError, "entry point", "entry axis")
    tool = robot.tool
    lo_ins = tool.shaft_margin_m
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
    phi = math.atan2(flange[1], flange[0])
    bounds = (ur5.Q_MIN_RAD + 1e-6, ur5.Q_MAX_RAD - 1e-6)
    best: DockResult | None = None
    seeds = itertools.product(
        (phi + math.pi, phi, phi + math.pi / 2, phi - math.pi / 2),
        (-math.pi / 2.5, -math.pi / 1.6),
        (math.pi / 2, -math.pi / 2),
        (-math.pi / 2,),
        (math.pi / 2, -math.pi / 2),
    )
    for s1, s2, s3, s4, s5 in seeds:
        seed = np.array([s1, s2, s3, s4, s5, 0.0])
        seed[0] = math.remainder(seed[0], 2 * math.pi)
        # Stage 1: the posture term picks a branch and a roll near the seed.
        sol = least_squares(
            lambda th, sd=seed: np.concatenate([_residual(robot, th, goal, n), 1e-3 * (th - sd)]),
            seed,
            bounds=bounds,
            xtol=1e-12,
            ftol=1e-12,
        )
        # Stage 2: the exact conditions only, from stage 1.
        sol = least_squares(
            lambda th: _residual(robot, th, goal, n),
            sol.x,
            bounds=bounds,
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
        )
        theta = sol.x
        res = _residual(robot, theta, goal, n)
        pos_err = float(np.linalg.norm(res[:3]))
        a = ur5.axes_and_flange(theta).R[:, 2]
        ax_err = math.acos(max(-1.0, min(1.0, float(a @ n))))
        if pos_err > tol_m or ax_err > tol_m / 0.1:
            continue
        cand = DockResult(np.append(theta, 0.0), pos_err, ax_err, _score(theta))
        if best is None or cand.score > best.score:
            best = cand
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
