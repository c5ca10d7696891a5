"""Coverage: which voxels of the lesion the tool has swept (what curettage has reached), in NumPy.

A world-aligned grid of cubic voxels (edge ``voxel_m``, default 1 mm) over the lesion's bounding
box; a voxel is *inside* when its centre is inside the closed lesion surface (``ClosedSurface``:
an ellipsoid or a mesh) and *covered* once its centre came within ``radius_m`` (the tool's radius,
default 2 mm) of the swept tip path:

    covered(c) ⇔ ∃ k: |c − seg_k(t*)| ≤ r,  t* = clip(((c − a_k)·d_k)/|d_k|², 0, 1),  d_k = b_k − a_k,

for every segment ``a_k → b_k`` between consecutive swept points (a capsule, so a fast tip leaves
no gaps between periods). ``fraction`` = covered / inside. Not the reach plan's ``coverage``
(``studies``: the share of voxels the controller *can* hold from a hole); this one is what the
tool *did* reach.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from numpy.typing import NDArray

from workstation.core.surface import ClosedSurface
from workstation.core.types import FloatArray

#: Default voxel edge [m]: 1 mm, a fifth of the tool's 5 mm diameter (the tool's reach resolved to
#: ±0.5 mm) and ~25k voxels for the shipped lesions (a 3 kB mask).
COVERAGE_VOXEL_M = 0.001
#: Default swept radius [m]: the 2 mm radius of the curette's working end around the tip.
COVERAGE_RADIUS_M = 0.002
#: Largest (segments × voxels) array one sweep step builds (~1 MB of float64 per temporary).
CHUNK_ELEMENTS = 120_000
#: Inside masks kept (per mesh and voxel size; the oldest is dropped beyond this).
INSIDE_KEPT_MAX = 8
_INSIDE_KEPT: dict[tuple[str, float], NDArray[np.bool_]] = {}


class CoverageGrid:
    """The lesion's voxels and which of them the tool swept (world frame, metres).

    Args:
        surface: the closed lesion surface.
        voxel_m: voxel edge [m] (0.2–10 mm).
        radius_m: swept radius around each point and segment [m] (> 0).

    Attributes:
        origin_m: centre of voxel (0, 0, 0) [m]. Shape (3,).
        shape: voxels along world x, y, z.
        inside: voxels whose centre is inside the surface. Shape ``shape``.
        n_inside: their count.
        version: grows by one at every sweep that covered a new voxel and at every reset.
    """

    def __init__(
        self, surface: ClosedSurface, voxel_m: float = COVERAGE_VOXEL_M, radius_m: float = COVERAGE_RADIUS_M
    ) -> None:
        if not (math.isfinite(voxel_m) and 2e-4 <= voxel_m <= 0.01):
            raise ValueError(f"coverage voxel_m: must be in [0.0002, 0.01] m, got {voxel_m!r}")
        if not (math.isfinite(radius_m) and 0.0 < radius_m <= 0.02):
            raise ValueError(f"coverage radius_m: must be in (0, 0.02] m, got {radius_m!r}")
        self.voxel_m = float(voxel_m)
        self.radius_m = float(radius_m)
        lo, hi = np.asarray(surface.lo_m, dtype=float), np.asarray(surface.hi_m, dtype=float)
        n = np.maximum(np.ceil((hi - lo) / voxel_m).astype(np.int64), 1)
        self.shape: tuple[int, int, int] = (int(n[0]), int(n[1]), int(n[2]))
        self.origin_m = (lo + hi) / 2 - (n - 1) * voxel_m / 2  # the grid centred on the box
        self._axes = [self.origin_m[k] + voxel_m * np.arange(n[k]) for k in range(3)]
        self.inside: NDArray[np.bool_] = self._inside(surface)
        self.n_inside = int(self.inside.sum())
        self._covered = np.zeros(self.shape, dtype=bool)
        self.n_covered = 0
        self.version = 0

    def _inside(self, surface: ClosedSurface) -> NDArray[np.bool_]:
        """The voxels whose centre is inside ``surface`` (read-only), kept per mesh and grid: a surface's
        ~25k signed distances cost ~0.5 s, and ``simulate`` (a study's every case) builds the same grid."""
        key = (
            hashlib.sha1(np.ascontiguousarray(surface.vertices).tobytes() + surface.faces.tobytes()).hexdigest(),
            self.voxel_m,
        )
        inside = _INSIDE_KEPT.get(key)
        if inside is None:
            centres = self.centres_m(np.ones(self.shape, dtype=bool))
            # Capped: a centre farther than the surface's band is answered from its grid cell's sign.
            sd = surface.signed_distance(centres, cap_m=max(surface.far_m, 0.0) or math.inf)
            inside = (sd <= 0.0).reshape(self.shape)
            inside.flags.writeable = False
            if len(_INSIDE_KEPT) >= INSIDE_KEPT_MAX:
                _INSIDE_KEPT.pop(next(iter(_INSIDE_KEPT)))
            _INSIDE_KEPT[key] = inside
        return inside

    # -- reading ---------------------------------------------------------------------------------
    @property
    def covered(self) -> NDArray[np.bool_]:
        """The swept voxels inside the lesion (a copy). Shape ``shape``."""
        return self._covered.copy()

    @property
    def fraction(self) -> float:
        """Covered share of the inside voxels, 0..1 (0 for a lesion with no voxel)."""
        return self.n_covered / self.n_inside if self.n_inside else 0.0

    @property
    def voxel_volume_m3(self) -> float:
        return self.voxel_m**3

    def centres_m(self, mask: NDArray[np.bool_]) -> FloatArray:
        """World centres of the voxels set in ``mask`` (shape ``shape``), C order [m]. Shape (N, 3)."""
        i, j, k = np.nonzero(mask)
        return np.column_stack([self._axes[0][i], self._axes[1][j], self._axes[2][k]])

    # -- writing ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Nothing covered."""
        self._covered[...] = False
        self.n_covered = 0
        self.version += 1

    def sweep(self, points_m: FloatArray, max_step_m: float = math.inf) -> int:
        """Mark the voxels within ``radius_m`` of each point and of each segment between consecutive
        points; a segment longer than ``max_step_m`` (a jump, e.g. a re-dock) is left out, its ends
        kept. ``points_m`` shape (P, 3) or (3,). Returns the count of newly covered voxels."""
        P = np.atleast_2d(np.asarray(points_m, dtype=float))
        if P.size == 0:
            return 0
        if P.ndim != 2 or P.shape[1] != 3:
            raise ValueError(f"coverage sweep: points of shape (P, 3) needed, got {P.shape}")
        P = P[np.all(np.isfinite(P), axis=1)]
        if len(P) == 0:
            return 0
        A, B = P[:-1], P[1:]
        long = np.linalg.norm(B - A, axis=1) > max_step_m
        A, B = A[~long], B[~long]
        if len(P) == 1 or np.any(long):  # the lone points (and the ends of left-out jumps) as spheres
            A = np.vstack([A, P])
            B = np.vstack([B, P])
        return int(self._sweep(A, B).sum())

    def sweep_counts(self, points_m: FloatArray) -> NDArray[np.int64]:
        """Sweep a path point by point: the voxels newly covered by each point's step (entry 0: the first
        point's sphere; entry k: the segment from point k − 1 to k), as ``sweep`` would one point at a
        time, at the cost of a few sweeps. ``points_m`` shape (N, 3). Returns shape (N,)."""
        P = np.asarray(points_m, dtype=float).reshape(-1, 3)
        if len(P) == 0:
            return np.zeros(0, dtype=np.int64)
        if not np.all(np.isfinite(P)):
            raise ValueError("coverage sweep_counts: the path has non-finite points")
        return self._sweep(np.vstack([P[:1], P[:-1]]), P)

    def _sweep(self, A: FloatArray, B: FloatArray) -> NDArray[np.int64]:
        """Cover the capsules ``A[s] → B[s]`` (S, 3) in order; the new voxels of each. Shape (S,)."""
        counts = np.zeros(len(A), dtype=np.int64)
        keep = np.flatnonzero(self._near_grid(A, B))
        A, B = A[keep], B[keep]
        for sl in self._chunks(A, B):
            counts[keep[sl]] = self._sweep_segments(A[sl], B[sl])
        new = int(counts.sum())
        if new:
            self.n_covered += new
            self.version += 1
        return counts

    def _near_grid(self, A: FloatArray, B: FloatArray) -> NDArray[np.bool_]:
        """Which segments' capsules may reach the grid's box (the others cover nothing). Shape (S,)."""
        r = self.radius_m + self.voxel_m
        lo = self.origin_m - r
        hi = self.origin_m + (np.asarray(self.shape) - 1) * self.voxel_m + r
        return np.asarray(np.all((np.maximum(A, B) >= lo) & (np.minimum(A, B) <= hi), axis=1))

    def _box(self, lo_m: FloatArray, hi_m: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Index ranges (end exclusive) of the voxels whose centre lies in ``[lo_m − r, hi_m + r]``."""
        h, r = self.voxel_m, self.radius_m
        lo = np.maximum(np.floor((lo_m - r - self.origin_m) / h).astype(np.int64), 0)
        hi = np.minimum(np.ceil((hi_m + r - self.origin_m) / h).astype(np.int64) + 1, self.shape)
        return lo, hi

    def _chunks(self, A: FloatArray, B: FloatArray) -> list[slice]:
        """Runs of consecutive segments swept together: a run grows while (its segments) × (the voxels
        of their joint box) stays below ``CHUNK_ELEMENTS`` (one period's steps share one small box)."""
        lo_s, hi_s = np.minimum(A, B), np.maximum(A, B)
        h = self.voxel_m
        out: list[slice] = []
        k = 0
        while k < len(A):
            # The joint box of segments k..e, for every e at once, and its voxel count (an upper bound).
            lo = np.minimum.accumulate(lo_s[k:], axis=0)
            hi = np.maximum.accumulate(hi_s[k:], axis=0)
            cells = np.prod((hi - lo + 2 * self.radius_m) / h + 2, axis=1)
            over = np.nonzero(np.arange(1, len(cells) + 1) * cells > CHUNK_ELEMENTS)[0]
            e = k + max(int(over[0]) if len(over) else len(cells), 1)
            out.append(slice(k, e))
            k = e
        return out

    def _sweep_segments(self, A: FloatArray, B: FloatArray) -> NDArray[np.int64]:
        """Cover the voxels within ``radius_m`` of any segment ``A[s] → B[s]`` (S, 3); returns the count
        each segment covered first (in order). Shape (S,)."""
        lo, hi = self._box(np.minimum(A, B).min(axis=0), np.maximum(A, B).max(axis=0))
        if np.any(hi <= lo):
            return np.zeros(len(A), dtype=np.int64)
        # Voxel centres relative to each segment's start, shape (S, nx, ny, nz) by broadcasting.
        x = self._axes[0][lo[0] : hi[0]][None, :, None, None] - A[:, 0, None, None, None]
        y = self._axes[1][lo[1] : hi[1]][None, None, :, None] - A[:, 1, None, None, None]
        z = self._axes[2][lo[2] : hi[2]][None, None, None, :] - A[:, 2, None, None, None]
        D = (B - A)[:, :, None, None, None]
        dd = np.maximum(np.sum((B - A) ** 2, axis=1), 1e-30)[:, None, None, None]
        t = np.clip((x * D[:, 0] + y * D[:, 1] + z * D[:, 2]) / dd, 0.0, 1.0)
        dist2 = (x - t * D[:, 0]) ** 2 + (y - t * D[:, 1]) ** 2 + (z - t * D[:, 2]) ** 2
        block = (slice(lo[0], hi[0]), slice(lo[1], hi[1]), slice(lo[2], hi[2]))
        hit = dist2 <= self.radius_m**2
        fresh = np.any(hit, axis=0) & self.inside[block] & ~self._covered[block]
        if len(A) == 1:
            n = int(np.count_nonzero(fresh))
            if n:
                self._covered[block] |= fresh
            return np.array([n], dtype=np.int64)
        self._covered[block] |= fresh
        return np.bincount(np.argmax(hit, axis=0)[fresh], minlength=len(A)).astype(np.int64)

    # -- compact form ----------------------------------------------------------------------------
    def packed(self, mask: NDArray[np.bool_] | None = None) -> bytes:
        """``mask`` (default the covered voxels) as bits in C order over ``shape`` (``np.packbits``,
        big-endian bit order): ``shape[0]·shape[1]·shape[2]`` bits, padded to a byte."""
        return np.packbits((self._covered if mask is None else mask).ravel()).tobytes()


def unpack_mask(data: bytes, shape: tuple[int, int, int]) -> NDArray[np.bool_]:
    """The inverse of ``CoverageGrid.packed``. Shape ``shape``."""
    n = shape[0] * shape[1] * shape[2]
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), count=n)
    return bits.astype(bool).reshape(shape)


#: The column ``simulate`` appends to ``frames.csv``: ``CoverageGrid.fraction`` after each frame.
COVERAGE_COLUMN = "coverage"


def coverage_over(
    surface: ClosedSurface,
    points_m: FloatArray,
    voxel_m: float = COVERAGE_VOXEL_M,
    radius_m: float = COVERAGE_RADIUS_M,
) -> tuple[FloatArray, CoverageGrid]:
    """The coverage after each point of a tip path (the path swept up to it, segment by segment):
    ``(fractions (N,), the grid at the end)``. ``points_m`` shape (N, 3), consecutive periods."""
    grid = CoverageGrid(surface, voxel_m, radius_m)
    counts = grid.sweep_counts(points_m)
    return np.cumsum(counts) / grid.n_inside if grid.n_inside else np.zeros(len(counts)), grid
