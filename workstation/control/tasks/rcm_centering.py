"""RCM centering: a soft pull of the shaft axis toward the RCM point, inside the hard ε polygon.

With ``c`` the shaft point closest to the RCM point ``r``, ``u = r − c``, ``J_c = ∂c/∂q`` and
``E = [e_1; e_2]`` the two unit directions perpendicular to the shaft (``StepContext.E``):

    f(Δq) = w_c² ‖E (c + J_c Δq − r)‖²  =  ‖A Δq − b‖²,    A = w_c E J_c,  b = w_c E u.

Only the offset across the shaft counts (sliding along it is the shaft range's business);
1 mm of RCM offset costs like ``w_c`` mm of tip error.
"""

from __future__ import annotations

import numpy as np

from workstation.control.linearization import StepContext
from workstation.control.tasks.base import TaskRows


class RcmCentering:
    """Rows ``A = w_c E J_c`` [m/rad | m/m], shape (2, 7); ``b = w_c E u`` [m], shape (2,).

    Args:
        weight: ``w_c`` [m of tip error per m of RCM offset], ≥ 0.
    """

    name = "rcm_centering"
    n_rows = 2

    def __init__(self, weight: float) -> None:
        if not weight >= 0:
            raise ValueError(f"RCM centering weight must be ≥ 0, got {weight}")
        self.weight = weight
        # w_c E [J_c | u] in one product: A and b are views of its columns.
        self._M = np.zeros((2, 8))
        self._rows = TaskRows(self._M[:, :7], self._M[:, 7])

    def rows(self, ctx: StepContext) -> TaskRows:
        cp = ctx.closest
        J_c_u = cp.J_c_u if cp.J_c_u is not None else np.column_stack((cp.J_c, cp.u))
        M = self._M
        np.matmul(ctx.E, J_c_u, M)
        np.multiply(self.weight, M, M)
        return self._rows
