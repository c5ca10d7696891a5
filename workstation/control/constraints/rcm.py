"""Virtual remote center of motion: an m-gon around the RCM point (report eq. 8, brief §4).

``c`` is the shaft-axis point closest to the RCM point ``r`` and ``u = r − c``. For unit normals
``v_k = cos(2πk/m) e_1 + sin(2πk/m) e_2`` perpendicular to the shaft axis, the polygon with
apothem ``ε_a`` keeps the linearized new closest point inside it:

    v_k · (J_c Δq) ≤ ε_a + v_k · u,        k = 0..m−1.

The polygon is *inscribed* in the circle of radius ε (``ε_a = ε cos(π/m)``), so satisfying the
rows implies ``|c − r| ≤ ε``; a circumscribed one would overshoot by ε(1/cos(π/m) − 1). For even
m the normals come in opposite pairs and each pair is one two-sided row, so m/2 rows are used.
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import Rows, StepContext, relax_hi, relax_lo


def reference_direction(n: np.ndarray) -> np.ndarray:
    """A fixed unit vector perpendicular to the entry axis ``n`` (the polygon's orientation)."""
    i = int(np.argmin(np.abs(n)))
    ref = np.zeros(3)
    ref[i] = 1.0
    m = ref - (ref @ n) * n
    return m / math.sqrt(float(m @ m))


def perpendicular_basis(a: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit ``e_1, e_2`` with ``(e_1, e_2, a)`` right-handed orthonormal, ``e_1`` along ``m`` ⟂ ``a``.

    ``m`` is fixed for an entry (``reference_direction``), so the polygon turns only as much as
    the shaft tilts: a basis picked afresh per frame could jump and let the point slip out.
    """
    e1 = m - (m @ a) * a
    e1 /= math.sqrt(float(e1 @ e1))
    e2 = np.array([a[1] * e1[2] - a[2] * e1[1], a[2] * e1[0] - a[0] * e1[2], a[0] * e1[1] - a[1] * e1[0]])
    return e1, e2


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
        self.apothem_m = eps_m * math.cos(math.pi / sides)
        self._paired = sides % 2 == 0
        k = np.arange(sides // 2 if self._paired else sides)
        ang = 2 * math.pi * k / sides
        self._cos = np.cos(ang)
        self._sin = np.sin(ang)

    @property
    def n_rows(self) -> int:
        return self.sides // 2 if self._paired else self.sides

    def normals(self, axis: np.ndarray, entry_axis: np.ndarray) -> np.ndarray:
        """The row normals ``v_k`` (one per row) for the shaft axis ``axis``. Shape (n_rows, 3)."""
        e1, e2 = perpendicular_basis(axis, reference_direction(entry_axis))
        return np.outer(self._cos, e1) + np.outer(self._sin, e2)

    def rows(self, ctx: StepContext) -> Rows:
        cp = ctx.closest
        V = self.normals(ctx.state.axis, ctx.entry_axis)
        G = V @ cp.J_c
        vu = V @ cp.u
        hi = relax_hi(self.apothem_m + vu)
        if self._paired:
            lo = relax_lo(-self.apothem_m + vu)
        else:
            lo = np.full(self.n_rows, -np.inf)
        return Rows(G=G, lo=lo, hi=hi)
