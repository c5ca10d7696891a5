"""Tip tracking, the primary task: the linearized tip reaches the period's target.

    f(Δq) = ‖p_tip + J_tip Δq − p_target‖²  =  ‖A Δq − b‖²,   A = J_tip,  b = p_target − p_tip,

with ``p_tip``, ``J_tip`` of the fitted snake model at ``q`` (world frame) and unit weight: the
other tasks' weights are relative to 1 m of tip error.
"""

from __future__ import annotations

import numpy as np

from workstation.control.linearization import StepContext
from workstation.control.tasks.base import TaskRows


class TipTracking:
    """Rows ``A = J_tip`` [m/rad | m/m], shape (3, 7); ``b = p_target − p_tip`` [m], shape (3,).

    ``A`` is the context's own ``J_tip`` (not copied); ``ctx.target_m`` must be set.
    """

    name = "tip"
    n_rows = 3

    def __init__(self) -> None:
        self._b = np.zeros(3)

    def rows(self, ctx: StepContext) -> TaskRows:
        target, st = ctx.target_m, ctx.state
        if target is None:
            raise ValueError("tip tracking needs the period's target (StepContext.target_m)")
        np.subtract(target, st.p_tip, self._b)
        return TaskRows(st.J_tip, self._b)
