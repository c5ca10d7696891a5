"""Step regularization: every coordinate of the step costs a little, ``f(Δq) = ‖W Δq‖²``.

``W = diag(w)`` with ``w`` [m/rad for the 6 joints, m/m for the cable]: a weight ``w_j`` makes
1 rad (or 1 m of cable) of motion cost like ``w_j`` m of tip error. It keeps the QP strictly
convex where the tasks leave directions free (``H = Σ AᵀA + W²``) and damps the step near
singularities. A diagonal task (``base``): it gives ``w`` rather than rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from workstation.control.linearization import StepContext
from workstation.core import FloatArray


class Regularization:
    """The weights ``w`` of ``‖diag(w) Δq‖²``. Shape (7,), fixed (not per step), read-only.

    Args:
        weights: 6 joints [m/rad] then the cable [m/m], each finite and ≥ 0.
    """

    name = "regularization"

    def __init__(self, weights: Sequence[float] | FloatArray) -> None:
        w = np.array(weights, dtype=float)
        if w.shape != (7,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"regularization weights: need 7 finite numbers ≥ 0, got {weights}")
        w.flags.writeable = False
        self._w = w

    def weights(self, ctx: StepContext) -> FloatArray:
        return self._w
