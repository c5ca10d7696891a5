"""The shaft may tilt at most ``θ_max`` away from the entry axis ``n`` (into the body).

With the shaft axis ``a`` and its rate ``∂a/∂q``: ``n · (a + (∂a/∂q) Δq) ≥ cos θ_max``, i.e.

    (n^T ∂a/∂q) Δq ≥ cos θ_max − n · a.

Not in the report; it keeps the tool from lying down on the cup and bounds the workspace
check of the path planner.
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import Rows
from workstation.control.linearization import StepContext

_INF1 = np.array([np.inf])
_INF1.flags.writeable = False


class EntryCone:
    name = "entry_cone"
    n_rows = 1

    def __init__(self, max_tilt_rad: float) -> None:
        if not (0 < max_tilt_rad < math.pi / 2):
            raise ValueError(f"max tilt must be in (0, 90°), got {math.degrees(max_tilt_rad):.1f}°")
        self.max_tilt_rad = max_tilt_rad
        self._cos = math.cos(max_tilt_rad)

    def rows(self, ctx: StepContext) -> Rows:
        n = ctx.entry_axis
        return Rows(
            G=(n @ ctx.closest.da_dq)[None, :],
            lo=np.array((min(self._cos - float(n @ ctx.state.axis), 0.0),)),
            hi=_INF1,
        )
