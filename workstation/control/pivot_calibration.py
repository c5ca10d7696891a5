"""Pivot calibration: the shaft point that stays in the hole while the tool is pivoted at docking.

At docking the shaft is pivoted in the screw hole through a few poses (tilts in two directions,
``pivot_axes``). The shaft point in the hole is fixed in the flange frame (``p_f``) and in the
world (``p_w``); with ``(R_i, t_i) = T_world_flange`` of the model at each measured pose:

    R_i p_f + t_i = p_w   ⇔   [R_i  −I] [p_f; p_w] = −t_i          (3 rows per pose, 6 unknowns)

solved in least squares (``fit_pivot``). Tilts about one axis only leave a line of solutions
(refused: ``PivotError``). The residual is what a rigid tool on the model's arm cannot explain
(the DH errors that move with the pose, the encoder noise). ``calibrated_tool`` moves the tool
model so that its shaft passes through ``p_f``; the controller then pivots about ``p_w``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics import ur5
from workstation.kinematics.coupled import ToolGeometry

#: Largest accepted ``σ_max / σ_min`` of the stacked ``[R_i  −I]`` (tilts of 15° in two directions give ~10).
MAX_CONDITION = 1e3


class PivotError(ValueError):
    """The poses do not determine a pivot point (too few, or tilted about one axis only)."""


class PivotFit(NamedTuple):
    """A pivot calibration's result.

    Attributes:
        p_flange_m: the fixed point in the flange frame [m]. Shape (3,).
        p_world_m: the fixed point in the world (the model's world) [m]. Shape (3,).
        residual_rms_m: RMS over the poses of ``|R_i p_f + t_i − p_w|`` [m].
        residual_max_m: the largest of them [m].
        poses: how many poses were fitted.
        condition: ``σ_max / σ_min`` of the least-squares matrix.
    """

    p_flange_m: FloatArray
    p_world_m: FloatArray
    residual_rms_m: float
    residual_max_m: float
    poses: int
    condition: float

    def to_dict(self) -> dict[str, object]:
        """JSON values (for ``summary.json``)."""
        return {
            "poses": self.poses,
            "p_flange_m": [float(x) for x in self.p_flange_m],
            "p_world_m": [float(x) for x in self.p_world_m],
            "residual_rms_m": self.residual_rms_m,
            "residual_max_m": self.residual_max_m,
            "condition": self.condition,
        }


def fit_pivot(R_world_flange: FloatArray, p_world_flange: FloatArray) -> PivotFit:
    """The least-squares pivot of flange poses ``R`` (shape (N, 3, 3)) and ``t`` [m] (shape (N, 3)).

    Raises:
        PivotError: fewer than 3 poses, non-finite poses, or a condition above ``MAX_CONDITION``
            (all tilts about one axis, or too small).
    """
    R = np.asarray(R_world_flange, dtype=float)
    t = np.asarray(p_world_flange, dtype=float)
    n = len(R)
    if R.shape != (n, 3, 3) or t.shape != (n, 3):
        raise PivotError(f"pivot poses must be R (N, 3, 3) and t (N, 3), got {R.shape} and {t.shape}")
    if n < 3:
        raise PivotError(f"a pivot calibration needs at least 3 poses, got {n}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise PivotError("pivot poses must be finite")
    A = np.concatenate([R, np.broadcast_to(-np.eye(3), (n, 3, 3))], axis=2).reshape(3 * n, 6)
    b = -t.reshape(3 * n)
    x, _, _, sv = np.linalg.lstsq(A, b, rcond=None)
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0.0 else math.inf
    if not condition <= MAX_CONDITION:
        raise PivotError(
            f"the pivot poses do not fix a point (condition {condition:.3g}): tilt the tool in two directions"
        )
    p_f, p_w = x[:3], x[3:]
    res = np.linalg.norm(R @ p_f + t - p_w, axis=1)
    return PivotFit(p_f, p_w, float(np.sqrt(np.mean(res**2))), float(res.max()), n, condition)


def fit_pivot_q(qs: FloatArray) -> PivotFit:
    """``fit_pivot`` of the model's flange poses at measured joints ``qs[:, :6]`` [rad]. Shape (N, ≥6)."""
    qs = np.asarray(qs, dtype=float)
    if qs.ndim != 2 or qs.shape[1] < 6:
        raise PivotError(f"pivot joints must have shape (N, 6 or 7), got {qs.shape}")
    R, p = ur5.flange_poses(np.ascontiguousarray(qs[:, :6]))
    return fit_pivot(R, p)


def pivot_axes(axis: FloatArray, tilt_deg: float, count: int) -> FloatArray:
    """``count`` shaft directions tilted by ``tilt_deg`` from the unit ``axis``, evenly around it
    (so the tilts are about at least two axes for ``count ≥ 3``). Shape (count, 3)."""
    n = np.asarray(axis, dtype=float) / float(np.linalg.norm(axis))
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    th = math.radians(tilt_deg)
    phis = 2.0 * math.pi * np.arange(count) / max(count, 1)
    side = np.cos(phis)[:, None] * e1 + np.sin(phis)[:, None] * e2
    return math.cos(th) * n + math.sin(th) * side


def calibrated_tool(tool: ToolGeometry, fit: PivotFit, hole_depth_m: float) -> ToolGeometry:
    """``tool`` moved in the flange frame so that its shaft point ``hole_depth_m`` from the flange
    (along the shaft: ``flange_to_snakebase_m − insertion``) is the fitted ``p_f``."""
    o = np.asarray(fit.p_flange_m, dtype=float) - np.array([0.0, 0.0, hole_depth_m])
    return replace(tool, mount_offset_m=(float(o[0]), float(o[1]), float(o[2])))
