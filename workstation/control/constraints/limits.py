"""Box constraints on the step: joint position limits, the cable range, and velocity limits.

Position (UR5 joints and the cable range of report eq. 9, ``0 ≤ q_sdm + Δq_sdm ≤ 9 mm``):

    q_min − q ≤ Δq ≤ q_max − q          (relaxed to "no further" when already outside)

Velocity, counted from the configuration at the start of the period:

    −q̇_max dt − (q − q_start) ≤ Δq ≤ q̇_max dt − (q − q_start)
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import Box, relax_hi, relax_lo
from workstation.control.linearization import StepContext


def _check_pair(name: str, lo: np.ndarray, hi: np.ndarray) -> None:
    if lo.shape != (7,) or hi.shape != (7,):
        raise ValueError(f"{name}: bounds must have shape (7,), got {lo.shape} and {hi.shape}")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"{name}: need lower < upper for every coordinate, got {lo} / {hi}")


class PositionLimits:
    """Joint position limits [rad] and the cable range [m] as one box."""

    name = "position_limits"

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        _check_pair(self.name, self.q_min, self.q_max)

    def box(self, ctx: StepContext) -> Box:
        return Box(lo=relax_lo(self.q_min - ctx.q), hi=relax_hi(self.q_max - ctx.q))


class VelocityLimits:
    """Joint speed limits [rad/s] and the cable speed limit [m/s]."""

    name = "velocity_limits"

    def __init__(self, qd_max: np.ndarray) -> None:
        self.qd_max = np.asarray(qd_max, dtype=float)
        if self.qd_max.shape != (7,) or not np.all(np.isfinite(self.qd_max)) or np.any(self.qd_max <= 0):
            raise ValueError(f"{self.name}: need 7 positive finite speeds, got {qd_max}")

    def box(self, ctx: StepContext) -> Box:
        used = ctx.q - ctx.q_start
        b = self.qd_max * ctx.dt_s
        return Box(lo=-b - used, hi=b - used)


class SingularityMargins:
    """Keeps the UR5 off its elbow and wrist singularities, on the branch it is on.

    The elbow is singular at ``θ_3 = 0`` (arm stretched) and the wrist at ``sin θ_5 = 0``. With a
    margin δ the step keeps ``|θ_3| ≥ δ`` on the current sign of θ_3, and θ_5 inside the open
    interval ``(kπ + δ, (k+1)π − δ)`` it is in now. Near a singularity the linearization sees no
    way through, so the controller would otherwise stall there, stretched and ill-conditioned.
    Already within the margin: no further (relaxed like the position limits).
    """

    name = "singularity_margins"

    def __init__(self, margin_rad: float = 0.1) -> None:
        if not (0 < margin_rad < 0.5):
            raise ValueError(f"{self.name}: margin must be in (0, 0.5) rad, got {margin_rad}")
        self.margin_rad = margin_rad
        self._lo0 = np.full(7, -np.inf)
        self._hi0 = np.full(7, np.inf)

    def box(self, ctx: StepContext) -> Box:
        d = self.margin_rad
        lo = self._lo0.copy()
        hi = self._hi0.copy()
        q3 = float(ctx.q[2])
        if q3 < 0:
            hi[2] = max(-d - q3, 0.0)
        else:
            lo[2] = min(d - q3, 0.0)
        q5 = float(ctx.q[4])
        k = math.floor(q5 / math.pi)
        lo[4] = min(k * math.pi + d - q5, 0.0)
        hi[4] = max((k + 1) * math.pi - d - q5, 0.0)
        return Box(lo=lo, hi=hi)
