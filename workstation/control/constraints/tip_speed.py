"""Tip speed limit: the tip moves at most ``v_max · dt`` per control period.

The ball ``|Δp| ≤ v_max dt`` is replaced by its inscribed cube (conservative by at most √3 along
the diagonals; exact bound: satisfying the rows implies the ball), per world axis:

    −b ≤ (p_tip − p_tip,start) + J_tip Δq ≤ b,      b = 0.98 · v_max dt / √3,

counted from the tip at the start of the period so re-linearizations share one budget; 2 % is
held back for the second-order error of the linearization (up to ~1 % of a 20 ms step measured).
"""

from __future__ import annotations

import math

from workstation.control.constraints.base import Rows, StepContext, relax_hi, relax_lo

#: Held back for the second-order difference between the linearized and the true tip motion
#: (measured up to ~1 % of a 20 ms step).
LINEARIZATION_MARGIN = 0.02


class TipSpeed:
    name = "tip_speed"
    n_rows = 3

    def __init__(self, max_speed_m_s: float) -> None:
        if not (math.isfinite(max_speed_m_s) and max_speed_m_s > 0):
            raise ValueError(f"tip speed limit must be a positive speed [m/s], got {max_speed_m_s}")
        self.max_speed_m_s = max_speed_m_s

    def rows(self, ctx: StepContext) -> Rows:
        b = (1.0 - LINEARIZATION_MARGIN) * self.max_speed_m_s * ctx.dt_s / math.sqrt(3.0)
        moved = ctx.state.p_tip - ctx.tip_start_m
        return Rows(G=ctx.state.J_tip, lo=relax_lo(-b - moved), hi=relax_hi(b - moved))
