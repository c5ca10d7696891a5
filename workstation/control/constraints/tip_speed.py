"""Tip speed limit: the tip moves at most ``v_max · dt`` per control period.

The ball ``|Δp| ≤ v_max dt`` is replaced by a box in an orthonormal frame ``U = [d; e_1; e_2]``
whose first axis ``d`` points from the period's start tip toward the target (the direction the
tip should move), and counted from the tip at the start of the period so re-linearizations
share one budget:

    −b ≤ U (p_tip − p_tip,start) + U J_tip Δq ≤ b,      b = 0.99 v_max dt · (1, 0.1, 0.1).

Satisfying the rows implies the ball (``0.99² (1 + 2 · 0.1²) < 1``), while the tip may move at
99 % of the limit toward its target; sideways it has 10 % (enough to correct). A cube in world
axes instead would allow only ``v_max / √3`` along an axis. Without a target direction (or when
the tip is on it) the box is the cube inscribed in the ball, in world axes. The rest of the 1 %
covers the linearization; the controller checks the true tip motion after the solve.
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import Rows, relax_hi, relax_lo
from workstation.control.linearization import StepContext

#: Fraction of the limit held back for the linearization error.
LINEARIZATION_MARGIN = 0.01
#: Sideways budget, as a fraction of the budget along the target direction.
SIDEWAYS = 0.1
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


class TipSpeed:
    name = "tip_speed"
    n_rows = 3

    def __init__(self, max_speed_m_s: float) -> None:
        if not (math.isfinite(max_speed_m_s) and max_speed_m_s > 0):
            raise ValueError(f"tip speed limit must be a positive speed [m/s], got {max_speed_m_s}")
        self.max_speed_m_s = max_speed_m_s

    def frame(self, ctx: StepContext) -> tuple[np.ndarray, np.ndarray]:
        """``(U, b)``: the rows' orthonormal frame (shape (3, 3)) and per-row bounds [m] (shape (3,))."""
        v_dt = (1.0 - LINEARIZATION_MARGIN) * self.max_speed_m_s * ctx.dt_s
        if ctx.target_m is not None:
            # Written out in floats: this runs every period, and small numpy calls cost more than the arithmetic.
            t, p0 = ctx.target_m, ctx.tip_start_m
            wx, wy, wz = float(t[0] - p0[0]), float(t[1] - p0[1]), float(t[2] - p0[2])
            norm = math.sqrt(wx * wx + wy * wy + wz * wz)
            if norm > 1e-12:
                dx, dy, dz = wx / norm, wy / norm, wz / norm
                # e1: the world axis least aligned with d, made perpendicular to it.
                ax, ay, az = abs(dx), abs(dy), abs(dz)
                if ax <= ay and ax <= az:
                    ex, ey, ez = 1.0 - dx * dx, -dx * dy, -dx * dz
                elif ay <= az:
                    ex, ey, ez = -dy * dx, 1.0 - dy * dy, -dy * dz
                else:
                    ex, ey, ez = -dz * dx, -dz * dy, 1.0 - dz * dz
                inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
                ex, ey, ez = ex * inv, ey * inv, ez * inv
                U = np.array(((dx, dy, dz), (ex, ey, ez), (dy * ez - dz * ey, dz * ex - dx * ez, dx * ey - dy * ex)))
                return U, np.array((v_dt, SIDEWAYS * v_dt, SIDEWAYS * v_dt))
        c = v_dt / math.sqrt(3.0)
        return _EYE3, np.array((c, c, c))

    def rows(self, ctx: StepContext) -> Rows:
        U, b = self.frame(ctx)
        G = U @ ctx.state.J_tip
        if ctx.tip_start_m is ctx.state.p_tip:  # the period's first linearization: nothing moved yet
            return Rows(G=G, lo=-b, hi=b)
        moved = U @ (ctx.state.p_tip - ctx.tip_start_m)
        return Rows(G=G, lo=relax_lo(-b - moved), hi=relax_hi(b - moved))
