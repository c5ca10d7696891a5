"""Virtual fixture: planar walls the operator places; the tip stays on each plane's allowed side.

A plane is a point ``p_0`` and a unit normal ``n`` pointing to the allowed side; with a margin
``m`` the tip keeps ``n · (p_tip − p_0) ≥ m``. One row per plane, exact for the linearized tip:

    n · (J_tip Δq) ≥ m + λ − n · (p_tip − p_0),

held ``λ`` beyond the limit for the second-order error; past it already, the step must come back
by ``ρ`` at least (no jump); off (zero, bounded far away) while the tip is farther than the activation distance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from workstation.control.constraints.base import (
    FIXTURE_ACTIVATION_M,
    FIXTURE_LINEARIZATION_M,
    FIXTURE_OFF_M,
    FIXTURE_RECOVERY_M,
    Rows,
)
from workstation.control.linearization import StepContext
from workstation.core import FloatArray


class Planes:
    """One row per plane ``(point_m (3,), unit normal (3,), margin_m)``."""

    name = "planes"

    def __init__(self, planes: Sequence[tuple[FloatArray, FloatArray, float]]) -> None:
        if not planes:
            raise ValueError(f"{self.name}: needs at least one plane")
        self.points = np.array([np.asarray(p, dtype=float) for p, _, _ in planes])
        N = np.array([np.asarray(n, dtype=float) for _, n, _ in planes])
        norms = np.linalg.norm(N, axis=1)
        if self.points.shape[1:] != (3,) or N.shape[1:] != (3,) or not np.all(np.isfinite(self.points)):
            raise ValueError(f"{self.name}: each plane needs a finite 3-vector point and normal")
        if not np.all(norms > 1e-9) or not np.all(np.isfinite(norms)):
            raise ValueError(f"{self.name}: a plane's normal must be a non-zero finite 3-vector")
        self.normals = N / norms[:, None]
        self.margins = np.array([float(m) for _, _, m in planes])
        if not np.all((self.margins >= 0) & (self.margins <= 0.005)):
            raise ValueError(f"{self.name}: margins must be in [0, 5] mm, got {self.margins.tolist()} m")

    @property
    def n_rows(self) -> int:
        return len(self.margins)

    def row_names(self) -> list[str]:
        return [f"{self.name}[{i}]" for i in range(self.n_rows)]

    def _height(self, p: FloatArray) -> FloatArray:
        """``n_i · (p − p_0,i) − m_i`` per plane [m]: > 0 on the allowed side of the margin."""
        return np.einsum("ij,ij->i", self.normals, np.asarray(p, dtype=float) - self.points) - self.margins

    def rows(self, ctx: StepContext) -> Rows:
        h = self._height(ctx.state.p_tip)
        G = self.normals @ ctx.state.J_tip
        lo = np.minimum(FIXTURE_LINEARIZATION_M - h, FIXTURE_RECOVERY_M)
        off = h > FIXTURE_LINEARIZATION_M + FIXTURE_ACTIVATION_M
        lo[off] = -FIXTURE_OFF_M
        G[off] = 0.0
        return Rows(G, lo, np.full(self.n_rows, np.inf))

    def project(self, target_m: FloatArray) -> tuple[FloatArray, list[str]]:
        t = np.asarray(target_m, dtype=float)
        moved: list[str] = []
        for _ in range(2):  # twice: the corner of two planes
            for i, h in enumerate(self._height(t)):
                if h < FIXTURE_LINEARIZATION_M:
                    t = t + (FIXTURE_LINEARIZATION_M - h) * self.normals[i]
                    moved.append(f"{self.name}[{i}]")
        return t, list(dict.fromkeys(moved))

    def excess_m(self, q: FloatArray, tip_m: FloatArray) -> float:
        return float(-self._height(tip_m).min())

    def clearance_m(self, tip_m: FloatArray) -> float:
        return float((self._height(tip_m) + self.margins).min())
