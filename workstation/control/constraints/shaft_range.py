"""The RCM stays on the straight shaft: not on the flexible part, not on the actuation unit.

With ``s`` the arc length of the closest shaft point from the shaft start (0 = end of the
actuation unit, ``L_shaft`` = snake base) and ``∂s/∂q`` from ``coupled.closest_point``:

    s_lo − s ≤ (∂s/∂q) Δq ≤ s_hi − s,    s_lo = margin,  s_hi = L_shaft − margin.

With the RCM allowed onto the flexible part (``ControllerSettings.rcm_on_snake_m`` = ``d_s``),
``s`` continues along the bending backbone (``kinematics.backbone``) and ``s_hi = L_shaft + d_s``.
"""

from __future__ import annotations

import numpy as np

from workstation.control.constraints.base import Rows
from workstation.control.linearization import StepContext

#: Beyond an end already: the step may not go farther, and creeps back by at most this per step [m]
#: (so the second-order error of successive steps cannot ratchet outward).
CREEP_BACK_M = 1e-6


class ShaftRange:
    name = "shaft_range"
    n_rows = 1

    def __init__(self, shaft_len_m: float, margin_m: float, onto_snake_m: float = 0.0) -> None:
        if not (margin_m >= 0 and 2 * margin_m < shaft_len_m):
            raise ValueError(f"shaft margin {margin_m} m must be ≥ 0 and leave room on a {shaft_len_m} m shaft")
        if not onto_snake_m >= 0:
            raise ValueError(f"the RCM's range onto the snake must be ≥ 0 m, got {onto_snake_m}")
        self.s_lo = margin_m
        self.s_hi = shaft_len_m - margin_m if onto_snake_m == 0.0 else shaft_len_m + onto_snake_m

    def rows(self, ctx: StepContext) -> Rows:
        s = ctx.closest.s
        back = CREEP_BACK_M
        return Rows(
            G=ctx.closest.ds_dq[None, :],
            lo=np.array((min(self.s_lo - s, back),)),
            hi=np.array((max(self.s_hi - s, -back),)),
        )
