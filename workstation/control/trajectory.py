"""Reference motion along a polyline at a constant tip speed.

A polyline of points ``P_0..P_{N−1}`` (closed: back to ``P_0``) is parameterized by arc length;
the reference moving at speed ``v`` is ``p_ref(t) = P(min(v t, L))``. Corners are kept sharp:
the reference turns at once, the controller's constraints decide how the tip follows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workstation.core import FloatArray


@dataclass(frozen=True)
class Polyline:
    """Arc-length parameterized polyline (world frame, metres).

    Attributes:
        points: vertices, the closing vertex repeated for a closed path. Shape (N, 3).
        cumlen: arc length at each vertex [m]. Shape (N,).
    """

    points: FloatArray
    cumlen: FloatArray

    @classmethod
    def through(cls, points: FloatArray, closed: bool = False) -> Polyline:
        p = np.asarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1:
            raise ValueError(f"points must have shape (N, 3) with N ≥ 1, got {p.shape}")
        if closed and len(p) > 1 and np.linalg.norm(p[-1] - p[0]) > 1e-12:
            p = np.vstack([p, p[:1]])
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        return cls(points=p, cumlen=np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length_m(self) -> float:
        return float(self.cumlen[-1])

    def at(self, s_m: float) -> FloatArray:
        """Point at arc length ``s_m`` (clamped to [0, L]). Shape (3,)."""
        if len(self.points) == 1 or s_m <= 0:
            return self.points[0].copy()
        if s_m >= self.length_m:
            return self.points[-1].copy()
        i = int(np.searchsorted(self.cumlen, s_m, side="right")) - 1
        i = min(max(i, 0), len(self.points) - 2)
        seg = self.cumlen[i + 1] - self.cumlen[i]
        f = 0.0 if seg <= 0 else (s_m - self.cumlen[i]) / seg
        return self.points[i] + f * (self.points[i + 1] - self.points[i])

    def at_many(self, s_m: np.ndarray) -> FloatArray:
        """``at`` of many arc lengths at once (the same arithmetic). Shape (N, 3)."""
        s = np.asarray(s_m, dtype=float)
        P, cum = self.points, self.cumlen
        if len(P) == 1:
            return np.repeat(P[:1], len(s), axis=0)
        i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(P) - 2)
        seg = cum[i + 1] - cum[i]
        f = np.divide(s - cum[i], seg, out=np.zeros_like(s), where=seg > 0)
        out = P[i] + f[:, None] * (P[i + 1] - P[i])
        out[s <= 0] = P[0]
        out[s >= self.length_m] = P[-1]
        return out

    def segment_index(self, s_m: float) -> int:
        """Index of the segment containing arc length ``s_m``."""
        i = int(np.searchsorted(self.cumlen, s_m, side="right")) - 1
        return min(max(i, 0), max(len(self.points) - 2, 0))
