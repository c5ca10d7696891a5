"""Virtual fixture: the tip stays inside the lesion surface, at least ``margin`` from its wall.

With the lesion's signed distance ``sd`` (> 0 outside; ``core.surface``) and, for each of the
``k`` nearest walls ``j`` (faces within ``d* + δ`` whose gradient directions ``n_j`` differ by 5°,
so both walls of a concave corner count, and the nearest face's neighbours across a facet edge):

    sd_j + n_j · (J_tip Δq) ≤ −margin − λ,        j = 1..k,

the linearization of each wall's distance, held ``λ`` inside for the second-order error. Beyond
the limit already, the step must come back by ``ρ`` at least (never a jump). Farther than the
activation distance from the limit the rows are off (±∞). The controller projects a target
beyond the wall onto ``sd = −margin − λ`` and checks the model tip after the solve.
"""

from __future__ import annotations

import math

import numpy as np

from workstation.control.constraints.base import (
    FIXTURE_ACTIVATION_M,
    FIXTURE_LINEARIZATION_M,
    FIXTURE_OFF_M,
    FIXTURE_RECOVERY_M,
    Rows,
)
from workstation.control.linearization import StepContext
from workstation.core import ClosedSurface, FloatArray

#: Walls whose gradient directions are closer than this count as one (cosine of 5°).
COS_DISTINCT = math.cos(math.radians(5.0))
#: Plus the nearest face's neighbours within this [m] whose normals differ by 0.5° or more: on a facet
#: edge one face's plane is not the wall's first-order model.
KINK_M = 5e-4
KINK_ROWS = 2
COS_KINK = math.cos(math.radians(0.5))


class TipInLesion:
    """``k`` rows keeping the tip inside ``surface`` by ``margin_m`` [m]."""

    name = "tip_in_lesion"

    def __init__(self, surface: ClosedSurface, margin_m: float, walls: int = 4) -> None:
        if not (math.isfinite(margin_m) and 0.0 <= margin_m <= 0.005):
            raise ValueError(f"{self.name}: margin must be in [0, 5] mm, got {margin_m} m")
        if not (isinstance(walls, int) and 1 <= walls <= 8):
            raise ValueError(f"{self.name}: walls must be an integer in 1..8, got {walls!r}")
        self.surface = surface
        self.margin_m = margin_m
        self.walls = walls
        self._limit = -margin_m - FIXTURE_LINEARIZATION_M
        # Queries need the exact distance only this close to the wall (farther: a lookup).
        self._cap = margin_m + FIXTURE_LINEARIZATION_M + FIXTURE_ACTIVATION_M + 1e-4

    @property
    def n_rows(self) -> int:
        return self.walls + KINK_ROWS

    def row_names(self) -> list[str]:
        return [self.name] * self.n_rows

    def rows(self, ctx: StepContext) -> Rows:
        k = self.n_rows
        G = np.zeros((k, 7))
        lo = np.full(k, -np.inf)
        hi = np.full(k, FIXTURE_OFF_M)
        p = ctx.state.p_tip
        if self.surface.nearest1(p, self._cap)[0] <= self._limit - FIXTURE_ACTIVATION_M:
            return Rows(G, lo, hi)  # far inside: one step cannot reach the wall
        near = self.surface.nearby(p, FIXTURE_ACTIVATION_M, self.walls, COS_DISTINCT)
        kink = self.surface.nearby(p, KINK_M, KINK_ROWS + 1, COS_KINK)  # its first is near's first
        normals = np.concatenate((near.normal, kink.normal[1:]))
        sd = np.concatenate((near.distance_m, kink.distance_m[1:]))
        n = len(sd)
        G[:n] = normals @ ctx.state.J_tip
        hi[:n] = np.maximum(self._limit - sd, -FIXTURE_RECOVERY_M)
        return Rows(G, lo, hi)

    def project(self, target_m: FloatArray) -> tuple[FloatArray, list[str]]:
        t = np.asarray(target_m, dtype=float)
        moved: list[str] = []
        for _ in range(2):  # twice: a concave corner's second wall
            sd, normal = self.surface.nearest1(t, self._cap)
            if sd <= self._limit:
                break
            t = t - (sd - self._limit) * normal
            moved = [self.name]
        return t, moved

    def excess_m(self, q: FloatArray, tip_m: FloatArray) -> float:
        return self.surface.nearest1(tip_m, self._cap)[0] + self.margin_m

    def clearance_m(self, tip_m: FloatArray) -> float:
        return -self.surface.nearest1(tip_m)[0]
