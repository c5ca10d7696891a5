"""Which tip positions the tool can reach through an RCM, checked before any motion.

With the shaft axis ``a`` through the RCM point ``r``, ``d`` the straight shaft beyond the RCM
(``d ∈ [margin, L_shaft − margin]``, the RCM must stay on the straight shaft) and the fitted
snake tip ``(p_x(q), 0, p_z(q))`` in the snake base frame, a tip at ``p`` has

    ρ = |p − r| = sqrt((d + p_z)² + p_x²),      β = ∠(p − r, a) = asin(p_x / ρ).

The roll of the shaft sweeps β around ``a``, and ``a`` may tilt up to ``θ_max`` from the entry
axis ``n`` (the entry cone). So ``p`` is reachable iff some cable value q gives a depth
``d = sqrt(ρ² − p_x²) − p_z`` in range and a β within ``[γ − θ_max, γ + θ_max]``, where
``γ = ∠(p − r, n)``. The UR5's own reach is checked by docking; this check covers the tool.

With the RCM allowed onto the flexible part (``rcm_on_snake_m``), the RCM may also sit at the
fraction ``f`` of the modelled backbone (``kinematics.backbone``): then the tip is at
``v = p(1) − p(f)`` from the RCM in the snake base frame, ``ρ = |v|``, ``β = atan2(v_x, v_z)``, and
``p`` is reachable iff some cable value and ``f ≤ rcm_on_snake_m / ℓ`` give ``ρ`` (interpolated
along ``f``) with ``β`` within the entry cone of ``γ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics import SnakeModel, ToolGeometry, arc_point, backbone_arc


@dataclass(frozen=True, slots=True)
class Unreachable:
    """One path point the tool cannot reach, and why."""

    index: int
    position_m: tuple[float, float, float]
    reason: str

    def __str__(self) -> str:
        x, y, z = self.position_m
        return f"path_m[{self.index}] = ({x:.4f}, {y:.4f}, {z:.4f}) m: {self.reason}"


class ToolWorkspace:
    """Reachability of tip positions for one entry."""

    def __init__(
        self,
        snake: SnakeModel,
        tool: ToolGeometry,
        rcm_m: FloatArray,
        entry_axis: FloatArray,
        max_tilt_rad: float,
        samples: int = 400,
        rcm_on_snake_m: float = 0.0,
        fractions: int = 60,
    ) -> None:
        self.r = np.asarray(rcm_m, dtype=float)
        n = np.asarray(entry_axis, dtype=float)
        self.n = n / np.linalg.norm(n)
        self.max_tilt = max_tilt_rad
        self.d_lo = tool.shaft_margin_m
        self.d_hi = tool.shaft_len_m - tool.shaft_margin_m
        q = np.linspace(0.0, snake.q_max_m, samples)
        tips = np.array([snake.tip(float(v))[:2] for v in q])
        self.px = tips[:, 0]
        self.pz = tips[:, 1]
        rho_min = np.hypot(self.d_lo + self.pz, self.px)
        rho_max = np.hypot(self.d_hi + self.pz, self.px)
        self.rho_min = self._rho_min_shaft = float(rho_min.min())
        self.rho_max = float(rho_max.max())
        self.flex: tuple[np.ndarray, np.ndarray] | None = None
        if rcm_on_snake_m > 0.0:
            rho_f = np.empty((samples, fractions))
            beta_f = np.empty((samples, fractions))
            for i, v in enumerate(q):
                g = backbone_arc(snake, float(v))
                tip = arc_point(g, 1.0)[0]
                for j, f in enumerate(np.linspace(0.0, min(1.0, rcm_on_snake_m / g.length_m), fractions)):
                    w = tip - arc_point(g, float(f))[0]
                    rho_f[i, j] = math.hypot(w[0], w[2])
                    beta_f[i, j] = math.atan2(w[0], w[2])
            self.flex = (rho_f, beta_f)
            self.rho_min = min(self.rho_min, float(rho_f.min()))

    def _flex_reaches(self, rho: float, gamma: float) -> bool:
        """Whether some (cable, fraction) with the RCM on the flexible part puts the tip at ``(ρ, γ)``."""
        assert self.flex is not None
        R, B = self.flex
        a, b = R[:, :-1] - rho, R[:, 1:] - rho
        i, j = np.nonzero((a <= 0) != (b <= 0))  # ρ crossed between fractions j and j + 1
        if len(i) == 0:
            return False
        t = a[i, j] / (a[i, j] - b[i, j])
        beta = B[i, j] + t * (B[i, j + 1] - B[i, j])
        tol = float(np.max(np.abs(np.diff(B, axis=1)), initial=0.0))
        return bool(np.any(np.abs(beta - gamma) <= self.max_tilt + tol))

    def why_unreachable(self, p: FloatArray) -> str | None:
        """None if the tool can put its tip at ``p`` [m], else the reason."""
        why = self._why_shaft(p)
        if why is None or self.flex is None:
            return why
        w = np.asarray(p, dtype=float) - self.r
        rho = float(np.linalg.norm(w))
        gamma = math.acos(max(-1.0, min(1.0, float(w @ self.n) / rho))) if rho > 0 else 0.0
        if self._flex_reaches(rho, gamma):
            return None
        return why + " (nor with the RCM on the flexible part)"

    def _why_shaft(self, p: FloatArray) -> str | None:
        """``why_unreachable`` with the RCM on the straight shaft."""
        w = np.asarray(p, dtype=float) - self.r
        rho = float(np.linalg.norm(w))
        if rho < self._rho_min_shaft:
            return (
                f"{rho * 1000:.1f} mm from the RCM, closer than the tool's nearest reach "
                f"{self._rho_min_shaft * 1000:.1f} mm"
            )
        if rho > self.rho_max:
            return f"{rho * 1000:.1f} mm from the RCM, beyond the tool's reach {self.rho_max * 1000:.1f} mm"
        gamma = math.acos(max(-1.0, min(1.0, float(w @ self.n) / rho)))
        inside = rho >= self.px  # q samples for which the point's radius can be met at all
        d = np.sqrt(np.maximum(rho * rho - self.px * self.px, 0.0)) - self.pz
        ok_depth = inside & (d >= self.d_lo - 1e-12) & (d <= self.d_hi + 1e-12)
        if not np.any(ok_depth):
            return f"{rho * 1000:.1f} mm from the RCM cannot be met within the straight shaft's insertion range"
        beta = np.arcsin(np.clip(self.px[ok_depth] / rho, 0.0, 1.0))
        lo, hi = gamma - self.max_tilt, gamma + self.max_tilt
        step = float(np.max(np.abs(np.diff(beta)), initial=0.0))
        if np.any((beta >= lo - step) & (beta <= hi + step)):
            return None
        return (
            f"{math.degrees(gamma):.1f}° off the entry axis, beyond the entry cone "
            f"({math.degrees(self.max_tilt):.0f}°) plus the snake's bend at this distance "
            f"(≤ {math.degrees(float(beta.max())):.1f}°)"
        )

    def check_path(self, path_m: FloatArray) -> list[Unreachable]:
        """Every path point that cannot be reached. Shape of ``path_m``: (N, 3)."""
        out = []
        for i, p in enumerate(np.asarray(path_m, dtype=float)):
            why = self.why_unreachable(p)
            if why is not None:
                out.append(Unreachable(i, (float(p[0]), float(p[1]), float(p[2])), why))
        return out
