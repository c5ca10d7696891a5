"""Virtual remote center of motion: an m-gon around the RCM point (report eq. 8, brief §4).

``c`` is the shaft-axis point closest to the RCM point ``r`` and ``u = r − c``. For unit normals
``v_k = cos(2πk/m) e_1 + sin(2πk/m) e_2`` perpendicular to the shaft axis, the polygon with
apothem ``ε_a`` keeps the linearized new closest point inside it:

    v_k · (J_c Δq) ≤ ε_a + v_k · u,        k = 0..m−1.

The polygon is *inscribed* in the circle of radius ε (``ε_a = ε cos(π/m)``, less a 2 % margin
for the linearization error), so satisfying the rows implies ``|c − r| ≤ ε``; a circumscribed
one would overshoot by ε(1/cos(π/m) − 1). For even
m the normals come in opposite pairs and each pair is one two-sided row, so m/2 rows are used.
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import Rows
from workstation.control.linearization import StepContext

#: Fraction of ε held back for the second-order (linearization) error of a step.
LINEARIZATION_MARGIN = 0.02
#: Fraction of ε a state outside the polygon must recover per step (10 µm for ε = 1 mm).
RECOVERY_PER_STEP = 0.01


def reference_direction(n: np.ndarray) -> np.ndarray:
    """A fixed unit vector perpendicular to the entry axis ``n`` (the polygon's orientation)."""
    i = int(np.argmin(np.abs(n)))
    ref = np.zeros(3)
    ref[i] = 1.0
    m = ref - (ref @ n) * n
    return m / math.sqrt(float(m @ m))


def perpendicular_basis(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``E = [e_1; e_2]``: ``(e_1, e_2, a)`` right-handed orthonormal, ``e_1`` along ``m`` ⟂ ``a``. Shape (2, 3).

    ``m`` is fixed for an entry (``reference_direction``), so the polygon turns only as much as
    the shaft tilts: a basis picked afresh per frame could jump and let the point slip out.
    """
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    mx, my, mz = float(m[0]), float(m[1]), float(m[2])
    d = mx * ax + my * ay + mz * az
    x, y, z = mx - d * ax, my - d * ay, mz - d * az
    inv = 1.0 / math.sqrt(x * x + y * y + z * z)
    x, y, z = x * inv, y * inv, z * inv
    return np.array(((x, y, z), (ay * z - az * y, az * x - ax * z, ax * y - ay * x)))


class RcmPolygon:
    """Keeps the shaft axis within ``eps_m`` of the RCM point."""

    name = "rcm"

    def __init__(self, eps_m: float = 1e-3, sides: int = 16) -> None:
        if not (math.isfinite(eps_m) and eps_m > 0):
            raise ValueError(f"eps_m must be a positive finite distance [m], got {eps_m}")
        if not (isinstance(sides, int) and 3 <= sides <= 64):
            raise ValueError(f"sides must be an integer in [3, 64], got {sides!r}")
        self.eps_m = eps_m
        self.sides = sides
        # Inscribed polygon, shrunk by 2 % of ε for the linearization error of one step (the
        # rows are exact for the linearized motion; the true motion differs at second order).
        self.apothem_m = (1.0 - LINEARIZATION_MARGIN) * eps_m * math.cos(math.pi / sides)
        self._paired = sides % 2 == 0
        k = np.arange(sides // 2 if self._paired else sides)
        ang = 2 * math.pi * k / sides
        self._cs = np.column_stack([np.cos(ang), np.sin(ang)])

    @property
    def n_rows(self) -> int:
        return self.sides // 2 if self._paired else self.sides

    @property
    def normals_basis(self) -> np.ndarray:
        """``(cos(2πk/m), sin(2πk/m))`` per row: ``v_k = cs_k0 e_1 + cs_k1 e_2``. Shape (n_rows, 2)."""
        return self._cs

    def normals(self, E: np.ndarray) -> np.ndarray:
        """The row normals ``v_k`` (one per row) from the basis ``E = [e_1; e_2]``. Shape (n_rows, 3)."""
        return self._cs @ E

    def rows(self, ctx: StepContext) -> Rows:
        cp = ctx.closest
        V = self.normals(ctx.E)
        if cp.J_c_u is not None:
            M = V @ cp.J_c_u
            G, vu = M[:, :7], M[:, 7]
        else:
            G, vu = V @ cp.J_c, V @ cp.u
        # Outside the polygon already (a disturbance, or the second-order error of the last
        # step): enlarge it to contain the current point less a small recovery, so the step may
        # not move farther out in any direction and creeps back in without a jump. Relaxing each
        # row on its own would let the point slide along a violated edge and drift outward.
        u = cp.u
        if float(u @ u) <= self.apothem_m * self.apothem_m:
            a = self.apothem_m  # |v·u| ≤ |u| ≤ the apothem: inside, nothing to relax (the usual case)
        else:
            reach = float(np.max(np.abs(vu))) if self._paired else float(np.max(-vu))
            a = max(self.apothem_m, reach - RECOVERY_PER_STEP * self.eps_m)
        hi = a + vu
        lo = -a + vu if self._paired else np.full(self.n_rows, -np.inf)
        return Rows(G=G, lo=lo, hi=hi)
