"""Virtual fixture: the bending snake's body stays inside the lesion or the hole's channel.

Points at fractions ``f_k`` of the modelled backbone (``kinematics.backbone``, the arc through
the fitted tip), with Jacobians ``J_k``, must lie in the lesion ∪ the channel: the cone around the
entry axis ``n`` beyond the RCM point ``r`` that the straight shaft sweeps through the bone, radius
``ρ_0`` at the hole and half-angle ``α`` (a point before the hole is outside the body and free).
With ``w = p − r``, the depth ``w·n`` and the radial part ``w_⊥``, the channel's signed distance is
``sd_ch = (|w_⊥| − ρ_0 − tan α · w·n) cos α`` (gradient ``cos α e_r − sin α n``, the cone's normal).
With the union's ``sd = min(sd_lesion, sd_ch)`` and its gradient ``n_k`` at each point:

    sd_k + n_k · (J_k Δq) ≤ −margin − λ,        k = 1..K,

relaxed and switched off as in ``tip_in_lesion``; the tip itself is that fixture's.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from workstation.control.constraints.base import (
    FIXTURE_ACTIVATION_M,
    FIXTURE_LINEARIZATION_M,
    FIXTURE_OFF_M,
    FIXTURE_RECOVERY_M,
    Rows,
)
from workstation.control.linearization import StepContext
from workstation.core import ClosedSurface, FloatArray
from workstation.kinematics import RobotModel, body_points

#: Fractions of the backbone checked (the base is the rigid shaft's end, the tip the tip fixture's).
BODY_FRACTIONS = (0.25, 0.5, 0.75)
#: Lesion rows per point: the nearest face and its neighbours within ``KINK_M`` whose normals differ
#: (a body point moves up to ~0.4 mm a period, across the mesh's facet edges, where one face's
#: plane is not the wall's first-order model).
WALLS_PER_POINT = 3
KINK_M = 5e-4
COS_KINK = math.cos(math.radians(0.5))


class BodyInLesion:
    """One row per body point keeping it in the lesion ∪ the channel by ``margin_m`` [m]."""

    name = "body_in_lesion"

    def __init__(
        self,
        model: RobotModel,
        surface: ClosedSurface,
        rcm_m: FloatArray,
        entry_axis: FloatArray,
        margin_m: float,
        channel_radius_m: float,
        channel_half_angle_deg: float = 10.0,
        fractions: tuple[float, ...] = BODY_FRACTIONS,
    ) -> None:
        if not (math.isfinite(margin_m) and 0.0 <= margin_m <= 0.005):
            raise ValueError(f"{self.name}: margin must be in [0, 5] mm, got {margin_m} m")
        if not (math.isfinite(channel_radius_m) and margin_m < channel_radius_m <= 0.02):
            raise ValueError(f"{self.name}: channel radius must be in (margin, 20 mm], got {channel_radius_m} m")
        self.model = model
        self.surface = surface
        self.margin_m = margin_m
        if not (math.isfinite(channel_half_angle_deg) and 0.0 <= channel_half_angle_deg <= 45.0):
            raise ValueError(f"{self.name}: channel half-angle must be in [0, 45]°, got {channel_half_angle_deg}")
        self.channel_radius_m = channel_radius_m
        self._cos = math.cos(math.radians(channel_half_angle_deg))
        self._sin = math.sin(math.radians(channel_half_angle_deg))
        self.fractions = np.asarray(fractions, dtype=float)
        self._limit = -margin_m - FIXTURE_LINEARIZATION_M
        self._cap = margin_m + FIXTURE_LINEARIZATION_M + FIXTURE_ACTIVATION_M + 1e-4  # exact within this
        self.set_entry(rcm_m, entry_axis)

    @property
    def n_rows(self) -> int:
        return len(self.fractions) * WALLS_PER_POINT

    def row_names(self) -> list[str]:
        return [self.name] * self.n_rows

    def set_entry(self, rcm_m: FloatArray, entry_axis: FloatArray) -> None:
        self.rcm_m = np.asarray(rcm_m, dtype=float)
        n = np.asarray(entry_axis, dtype=float)
        self.entry_axis = n / np.linalg.norm(n)

    def union_distance(self, P: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """``(sd, n, in_channel)``: the union's signed distance [m] (shape (K,)), its gradient (K, 3) at
        points ``P``, and whether the channel gave it (K,)."""
        les = self.surface.closest(P, self._cap)
        w = P - self.rcm_m
        depth = w @ self.entry_axis
        radial = w - depth[:, None] * self.entry_axis
        rad = np.linalg.norm(radial, axis=1)
        tan = self._sin / self._cos
        sd_ch = np.where(depth < 0.0, -np.inf, (rad - self.channel_radius_m - tan * depth) * self._cos)
        e_r = radial / np.where(rad > 1e-12, rad, 1.0)[:, None]
        n_ch = self._cos * e_r - self._sin * self.entry_axis
        in_ch = sd_ch < les.distance_m
        return np.where(in_ch, sd_ch, les.distance_m), np.where(in_ch[:, None], n_ch, les.normal), in_ch

    def rows(self, ctx: StepContext) -> Rows:
        k = self.n_rows
        G = np.zeros((k, 7))
        hi = np.full(k, FIXTURE_OFF_M)
        bp = body_points(self.model, ctx.state, self.fractions)
        sd, n, in_ch = self.union_distance(bp.p_m)
        for i in range(len(self.fractions)):
            if sd[i] <= self._limit - FIXTURE_ACTIVATION_M:
                continue  # far inside: one step cannot reach the wall
            j = i * WALLS_PER_POINT
            if in_ch[i]:  # in the channel: its wall
                G[j] = n[i] @ bp.J[i]
                hi[j] = max(self._limit - sd[i], -FIXTURE_RECOVERY_M)
                continue
            near = self.surface.nearby(bp.p_m[i], KINK_M, WALLS_PER_POINT, COS_KINK)
            m = len(near.distance_m)
            G[j : j + m] = near.normal @ bp.J[i]
            hi[j : j + m] = np.maximum(self._limit - near.distance_m, -FIXTURE_RECOVERY_M)
        return Rows(G, np.full(k, -np.inf), hi)

    def project(self, target_m: FloatArray) -> tuple[FloatArray, list[str]]:
        return np.asarray(target_m, dtype=float), []  # the body follows from the tip: nothing to move

    def excess_m(self, q: FloatArray, tip_m: FloatArray) -> float:
        st = self.model.evaluate(np.asarray(q, dtype=float))
        sd, _, _ = self.union_distance(body_points(self.model, st, self.fractions).p_m)
        return float(sd.max()) + self.margin_m

    def clearance_m(self, tip_m: FloatArray) -> float:
        return math.inf  # the readout's wall is the tip's; the body's margin shows as binding
