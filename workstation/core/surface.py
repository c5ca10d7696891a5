"""A closed triangle surface (world frame, metres): signed distance and nearest points, in NumPy.

The lesion wall the virtual fixtures hold the tip inside. The nearest point of a triangle is found
region by region (its three vertices, three edges or its interior); the sign comes from the
*angle-weighted pseudonormal* of that feature (the face normal, the sum of an edge's two face
normals, the angle-weighted sum at a vertex), which is exact for a closed, consistently oriented
mesh (Bærentzen & Aanæs, 2005):

    sd(p) = ± |p − c|,   + (outside) iff (p − c) · N_feature > 0.

Candidate faces come from a k-d tree of the face centroids: the nearest face's centroid lies within
``d_c + r_max`` of ``p`` (``d_c`` the nearest centroid's distance, ``r_max`` the largest centroid-
to-vertex distance), so a ball query of that radius holds it. The mesh is validated where it enters
(finite, closed, every edge shared by two faces of opposite orientation, not degenerate, not
absurdly large); an inward-facing mesh is turned outward.
"""

from __future__ import annotations

import math
import os
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage
from scipy.spatial import cKDTree

from workstation.core.anatomy import DEFAULT_ANATOMY, Anatomy
from workstation.core.types import FloatArray

#: Largest accepted extent of a lesion mesh [m] (anything larger is a unit mistake: mm read as m).
LESION_MAX_EXTENT_M = 0.15
#: Most faces accepted (a segmentation mesh beyond this should be decimated first).
MAX_FACES = 200_000
#: The compiled queries' grid: a face is a candidate in every cell within this of its box [m] ...
GRID_BAND_M = 0.004
#: ... of cells this size at least [m] (larger for large meshes: at most ``GRID_MAX_CELLS`` per axis).
GRID_CELL_M = 0.002
GRID_MAX_CELLS = 96


def load_kernel() -> Any:
    """``core.surface_kernel`` (numba), or None where numba is missing or ``WORKSTATION_JIT=0``."""
    if os.environ.get("WORKSTATION_JIT", "1") == "0":
        return None
    try:
        from workstation.core import surface_kernel
    except ImportError:
        return None
    return surface_kernel


class SurfaceError(ValueError):
    """A mesh that cannot be a closed surface; the message says why in one line."""


class Closest(NamedTuple):
    """Nearest surface points of query points (world frame, SI).

    Attributes:
        distance_m: signed distance, > 0 outside. Shape (P,).
        point_m: the nearest surface point. Shape (P, 3).
        normal: unit outward direction of the signed distance's gradient at the query point
            (``±(p − c) / |p − c|``; the feature's pseudonormal on the surface). Shape (P, 3).
        face: index of the nearest face. Shape (P,).
    """

    distance_m: FloatArray
    point_m: FloatArray
    normal: FloatArray
    face: NDArray[np.int64]


def _unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0.0, n, 1.0)


class ClosedSurface:
    """A closed, outward-oriented triangle mesh with signed-distance queries.

    Args:
        vertices: vertex positions [m]. Shape (V, 3).
        faces: vertex indices of each triangle. Shape (F, 3).
        name: what the mesh is, for messages ("lesion mesh").
        max_extent_m: largest accepted bounding-box side [m].
    """

    def __init__(
        self,
        vertices: FloatArray,
        faces: NDArray[np.integer],
        name: str = "lesion mesh",
        max_extent_m: float = LESION_MAX_EXTENT_M,
    ) -> None:
        self.name = name
        self._max_extent_m = max_extent_m
        #: Beyond this distance [m] a capped query (``closest(cap_m=…)``) may answer by lookup.
        self.far_m = 0.0
        V = np.array(vertices, dtype=float)
        F = np.array(faces)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
            raise SurfaceError(f"{name}: needs at least 4 vertices of shape (V, 3), got {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or len(F) < 4:
            raise SurfaceError(f"{name}: is empty or not a triangle mesh (faces of shape {F.shape})")
        if len(F) > MAX_FACES:
            raise SurfaceError(f"{name}: {len(F)} faces, more than {MAX_FACES}: decimate it first")
        if not np.issubdtype(F.dtype, np.integer):
            raise SurfaceError(f"{name}: face indices must be integers, got {F.dtype}")
        if not np.all(np.isfinite(V)):
            raise SurfaceError(f"{name}: has non-finite vertex coordinates")
        if F.min() < 0 or F.max() >= len(V):
            raise SurfaceError(f"{name}: face indices outside 0..{len(V) - 1}")
        F = F.astype(np.int64)
        extent = float(np.max(V[F].reshape(-1, 3).max(axis=0) - V[F].reshape(-1, 3).min(axis=0)))
        if extent > max_extent_m:
            raise SurfaceError(
                f"{name}: {extent:.3g} m across, larger than {max_extent_m} m: meshes are in metres "
                f"(is the file in millimetres?)"
            )
        self._check_closed(F, len(V))
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        cross = np.cross(b - a, c - a)
        area2 = np.linalg.norm(cross, axis=1)
        tiny = 1e-12 * max(extent, 1e-9) ** 2
        if np.any(area2 <= tiny):
            raise SurfaceError(f"{name}: {int(np.sum(area2 <= tiny))} degenerate (zero-area) faces")
        volume = float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0
        if abs(volume) <= 1e-6 * extent**3:
            raise SurfaceError(f"{name}: encloses no volume")
        if volume < 0:  # faces wound inward: turn them outward
            F = F[:, [0, 2, 1]]
            a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
            cross = -cross
            volume = -volume
        self.vertices = V
        self.faces = F
        self.volume_m3 = volume
        self.extent_m = extent
        self.lo_m = V.min(axis=0)
        self.hi_m = V.max(axis=0)
        for arr in (self.vertices, self.faces):
            arr.flags.writeable = False
        self._a, self._ab, self._ac = a, b - a, c - a
        N = cross / area2[:, None]
        self._N = N
        self._EN = self._edge_normals(F, N)
        self._VN = self._vertex_normals(V, F, N)
        centroids = (a + b + c) / 3.0
        self._cen = centroids
        self._rad = np.max(np.linalg.norm(np.stack((a, b, c), axis=1) - centroids[:, None], axis=2), axis=1)
        self._r_max = float(self._rad.max())
        self._tree = cKDTree(centroids)
        self._kernel = load_kernel()
        if self._kernel is not None:
            self._build_grid(np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c))

    def _build_grid(self, lo: FloatArray, hi: FloatArray) -> None:
        h = max(GRID_CELL_M, float(np.max(self.hi_m - self.lo_m)) / GRID_MAX_CELLS)
        band = max(GRID_BAND_M, 2.0 * h)
        origin = self.lo_m - band - h
        dims = np.ceil((self.hi_m + band + h - origin) / h).astype(np.int64)
        start, cell_faces = self._kernel.build_grid(lo, hi, origin, h, dims, band)
        # Cells without candidates are farther than ``band`` from the surface, wholly inside or outside
        # it: those connected to the grid's border are outside (+1), the others inside (−1).
        empty = (np.diff(start) == 0).reshape(tuple(int(d) for d in dims))
        labels, _ = ndimage.label(empty)
        border = np.unique(
            np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(), labels[..., [0, -1]].ravel()])
        )
        sign = np.where(empty, np.where(np.isin(labels, border[border > 0]), 1, -1), 0).astype(np.int64)
        self._grid = (origin, h, dims, band, start, cell_faces, sign.ravel())
        self.far_m = band
        clu, clu_faces = self._clusters()
        self._k_args = (
            self._a,
            self._ab,
            self._ac,
            self.faces,
            self._N,
            self._EN,
            self._VN,
            self._cen,
            self._rad,
            clu,
            clu_faces,
            *self._grid,
        )
        self._row = np.empty((1, 7))

    def _clusters(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """Bounding spheres ``(center, radius)`` of runs of ``CLUSTER`` faces in the Morton order of their
        centroids (spatially compact runs), and that order."""
        size = self._kernel.CLUSTER
        span = np.maximum(self.hi_m - self.lo_m, 1e-12)
        cells = np.clip(((self._cen - self.lo_m) / span * 1023).astype(np.int64), 0, 1023)
        code = np.zeros(len(cells), dtype=np.int64)
        for bit in range(10):
            for axis in range(3):
                code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
        order = np.argsort(code, kind="stable")
        n = len(order)
        clu = np.empty(((n + size - 1) // size, 4))
        for c in range(len(clu)):
            f = order[c * size : (c + 1) * size]
            center = self._cen[f].mean(axis=0)
            clu[c, :3] = center
            clu[c, 3] = float(np.max(np.linalg.norm(self._cen[f] - center, axis=1) + self._rad[f]))
        return clu, order.astype(np.int64)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled as its mesh (it crosses to the control process at spawn); rebuilt on load."""
        return {"vertices": self.vertices, "faces": self.faces, "name": self.name, "max": self._max_extent_m}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["vertices"], state["faces"], state["name"], state["max"])  # type: ignore[misc]

    @property
    def compiled(self) -> bool:
        """Whether the queries run compiled (``core.surface_kernel``)."""
        return self._kernel is not None

    # ---------------------------------------------------------------- validation + normals ------
    def _check_closed(self, F: NDArray[np.int64], n_vertices: int) -> None:
        """Every directed edge once, and its reverse once: closed, manifold, consistently wound."""
        u = F[:, [0, 1, 2]].ravel()
        v = F[:, [1, 2, 0]].ravel()
        key = u * n_vertices + v
        uniq, counts = np.unique(key, return_counts=True)
        if np.any(counts > 1):
            raise SurfaceError(
                f"{self.name}: {int(np.sum(counts > 1))} edges are shared by faces of the same orientation "
                f"(not manifold or inconsistently oriented)"
            )
        rev = v * n_vertices + u
        missing = int(np.sum(~np.isin(rev, uniq)))
        if missing:
            raise SurfaceError(f"{self.name}: not watertight ({missing} open edges)")

    @staticmethod
    def _edge_normals(F: NDArray[np.int64], N: FloatArray) -> FloatArray:
        """Pseudonormal of edge k (vertex k → k+1) of each face: the two adjacent faces' normals summed. (F, 3, 3)."""
        n_v = int(F.max()) + 1
        u = F[:, [0, 1, 2]].ravel()
        v = F[:, [1, 2, 0]].ravel()
        order = np.argsort(u * n_v + v)
        sorted_keys = (u * n_v + v)[order]
        twin = order[np.searchsorted(sorted_keys, v * n_v + u)]  # the directed edge v → u
        face_of = np.repeat(np.arange(len(F)), 3)
        EN = N[face_of] + N[face_of[twin]]
        return _unit(EN).reshape(len(F), 3, 3)

    @staticmethod
    def _vertex_normals(V: FloatArray, F: NDArray[np.int64], N: FloatArray) -> FloatArray:
        """Angle-weighted pseudonormal of every vertex. Shape (V, 3)."""
        VN = np.zeros_like(V)
        for k in range(3):
            p = V[F[:, k]]
            e1 = _unit(V[F[:, (k + 1) % 3]] - p)
            e2 = _unit(V[F[:, (k + 2) % 3]] - p)
            angle = np.arccos(np.clip(np.einsum("ij,ij->i", e1, e2), -1.0, 1.0))
            np.add.at(VN, F[:, k], angle[:, None] * N)
        return _unit(VN)

    # ---------------------------------------------------------------- queries -----------------
    def _pairs(self, P: FloatArray, delta_m: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(point index, face index) of every face that may lie within ``d* + delta_m`` of each point."""
        d_c, _ = self._tree.query(P)
        balls = self._tree.query_ball_point(P, d_c + self._r_max + delta_m + 1e-9)
        sizes = np.fromiter((len(b) for b in balls), dtype=np.int64, count=len(balls))
        pts = np.repeat(np.arange(len(P)), sizes)
        faces = np.fromiter((f for b in balls for f in b), dtype=np.int64, count=int(sizes.sum()))
        return pts, faces

    def _closest_on_faces(
        self, P: FloatArray, faces: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Nearest point of face ``faces[i]`` to ``P[i]`` by regions: ``(point, distance, pseudonormal, sign)``."""
        a, ab, ac = self._a[faces], self._ab[faces], self._ac[faces]
        ap = P - a
        d1 = np.einsum("ij,ij->i", ab, ap)
        d2 = np.einsum("ij,ij->i", ac, ap)
        d3 = d1 - np.einsum("ij,ij->i", ab, ab)  # ab · (p − b)
        d4 = d2 - np.einsum("ij,ij->i", ac, ab)  # ac · (p − b)
        d5 = d1 - np.einsum("ij,ij->i", ab, ac)  # ab · (p − c)
        d6 = d2 - np.einsum("ij,ij->i", ac, ac)  # ac · (p − c)
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ab = d1 / (d1 - d3)
            t_ac = d2 / (d2 - d6)
            t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            inv = 1.0 / (va + vb + vc)
        # Feature codes: 0, 1, 2 the vertices a, b, c; 3, 4, 5 the edges ab, bc, ca; 6 the face.
        conds = [
            (d1 <= 0) & (d2 <= 0),
            (d3 >= 0) & (d4 <= d3),
            (vc <= 0) & (d1 >= 0) & (d3 <= 0),
            (d6 >= 0) & (d5 <= d6),
            (vb <= 0) & (d2 >= 0) & (d6 <= 0),
            (va <= 0) & (d4 >= d3) & (d5 >= d6),
        ]
        feature = np.select(conds, [0, 1, 3, 2, 5, 4], default=6)
        s = np.select(
            [feature == 1, feature == 3, feature == 4, feature == 6], [1.0, t_ab, 1.0 - t_bc, vb * inv], default=0.0
        )
        t = np.select(
            [feature == 2, feature == 5, feature == 4, feature == 6], [1.0, t_ac, t_bc, vc * inv], default=0.0
        )
        c = a + s[:, None] * ab + t[:, None] * ac
        pn = np.where((feature == 6)[:, None], self._N[faces], 0.0)
        is_edge = (feature >= 3) & (feature <= 5)
        if np.any(is_edge):
            e = np.flatnonzero(is_edge)
            pn[e] = self._EN[faces[e], feature[e] - 3]
        is_vertex = feature <= 2
        if np.any(is_vertex):
            vtx = np.flatnonzero(is_vertex)
            pn[vtx] = self._VN[self.faces[faces[vtx], feature[vtx]]]
        w = P - c
        dist = np.linalg.norm(w, axis=1)
        sign = np.where(np.einsum("ij,ij->i", w, pn) > 0.0, 1.0, -1.0)
        return c, dist, pn, sign

    def _closest_of(
        self, P: FloatArray, pts: NDArray[np.int64], faces: NDArray[np.int64]
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        c, dist, pn, sign = self._closest_on_faces(P[pts], faces)
        w = P[pts] - c
        with np.errstate(divide="ignore", invalid="ignore"):
            grad = np.where((dist > 1e-12)[:, None], sign[:, None] * w / dist[:, None], pn)
        return c, dist, sign * dist, grad, pn

    def closest(self, points_m: FloatArray, cap_m: float = math.inf) -> Closest:
        """The nearest surface point of each point and its signed distance. ``points_m`` shape (P, 3) or (3,).

        With ``cap_m`` a point farther than it from the surface may come back as ``±cap_m`` (the
        sign exact, point and normal meaningless): on the compiled path, a point farther than
        ``far_m`` then costs a lookup instead of a search of every face."""
        P = np.atleast_2d(np.asarray(points_m, dtype=float))
        if self._kernel is not None:
            out = np.empty((len(P), 7))
            row = self._row
            query = self._kernel.query
            cap = float(cap_m)
            for i in range(len(P)):
                query(np.ascontiguousarray(P[i]), 0.0, 1, 2.0, cap, *self._k_args, row)
                out[i] = row[0]
            return Closest(out[:, 0], out[:, 1:4], out[:, 4:7], np.full(len(P), -1, dtype=np.int64))
        pts, faces = self._pairs(P, 0.0)
        c, dist, sd, grad, _ = self._closest_of(P, pts, faces)
        # The smallest distance per point: candidates are grouped by point in order.
        order = np.lexsort((dist, pts))
        first = order[np.searchsorted(pts[order], np.arange(len(P)))]
        return Closest(sd[first], c[first], grad[first], faces[first])

    def nearest1(self, point_m: FloatArray, cap_m: float = math.inf) -> tuple[float, FloatArray]:
        """``(signed distance [m], outward gradient (3,))`` of one point: ``closest`` without its
        per-call arrays (the fixtures' hot path). The gradient is a view, valid until the next call."""
        if self._kernel is None:
            c = self.closest(point_m, cap_m)
            return float(c.distance_m[0]), c.normal[0]
        p = (
            point_m
            if point_m.flags.c_contiguous and point_m.dtype == np.float64
            else np.ascontiguousarray(point_m, float)
        )
        row = self._row
        self._kernel.query(p, 0.0, 1, 2.0, float(cap_m), *self._k_args, row)
        return float(row[0, 0]), row[0, 4:7]

    def signed_distance(self, points_m: FloatArray, cap_m: float = math.inf) -> FloatArray:
        """Signed distance of each point to the surface [m] (> 0 outside; ``closest``'s ``cap_m``). Shape (P,)."""
        return self.closest(points_m, cap_m).distance_m

    def nearby(self, point_m: FloatArray, delta_m: float, k_max: int, cos_distinct: float) -> Closest:
        """Up to ``k_max`` walls near one point: of the faces within ``d* + delta_m`` (``d*`` its distance to
        the surface), nearest first, each kept only if its gradient direction differs from every kept
        one's (cosine below ``cos_distinct``), so a concave corner gives one entry per wall. Entry 0 is the
        nearest (``closest``); ``face`` is −1 on the compiled path."""
        P = np.ascontiguousarray(np.asarray(point_m, dtype=float).reshape(3))
        if self._kernel is not None:
            out = np.empty((k_max, 7))
            n = self._kernel.query(P, delta_m, k_max, cos_distinct, math.inf, *self._k_args, out)
            return Closest(out[:n, 0], out[:n, 1:4], out[:n, 4:7], np.full(n, -1, dtype=np.int64))
        P2 = P.reshape(1, 3)
        pts, faces = self._pairs(P2, delta_m)
        c, dist, sd, grad, _ = self._closest_of(P2, pts, faces)
        order = np.argsort(dist, kind="stable")
        keep: list[int] = []
        for i in order:
            if dist[i] > dist[order[0]] + delta_m or len(keep) >= k_max:
                break
            if all(float(grad[i] @ grad[j]) < cos_distinct for j in keep):
                keep.append(int(i))
        idx = np.array(keep, dtype=np.int64)
        return Closest(sd[idx], c[idx], grad[idx], faces[idx])

    def contains(self, points_m: FloatArray) -> NDArray[np.bool_]:
        """Whether each point is inside (signed distance ≤ 0). Shape (P,)."""
        return self.signed_distance(points_m) <= 0.0


# -- meshes made here --------------------------------------------------------------------------
def icosphere(subdivisions: int) -> tuple[FloatArray, NDArray[np.int64]]:
    """Unit sphere: the icosahedron with each triangle split in four ``subdivisions`` times,
    new vertices pushed onto the sphere. Returns vertices (V, 3) and outward-wound faces (F, 3)."""
    g = (1.0 + math.sqrt(5.0)) / 2.0
    V = np.array(
        [(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g), (0, -1, -g), (0, 1, -g)]
        + [(g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)],
        dtype=float,
    )
    F = np.array(
        [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2)]
        + [(10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5)]
        + [(2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)],
        dtype=np.int64,
    )
    V = _unit(V)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inverse = np.unique(edges, axis=0, return_inverse=True)
        mids = len(V) + inverse.reshape(3, -1).T  # new vertex of edge (0,1), (1,2), (2,0) per face
        V = np.concatenate([V, _unit(0.5 * (V[uniq[:, 0]] + V[uniq[:, 1]]))])
        a, b, c = F[:, 0], F[:, 1], F[:, 2]
        m01, m12, m20 = mids[:, 0], mids[:, 1], mids[:, 2]
        F = np.concatenate(
            [np.stack(x, axis=1) for x in ((a, m01, m20), (b, m12, m01), (c, m20, m12), (m01, m12, m20))]
        )
    return V, F


def ellipsoid_surface(
    center_m: FloatArray,
    R_world_ellipsoid: FloatArray,
    semi_axes_m: FloatArray,
    subdivisions: int = 4,
    name: str = "lesion ellipsoid",
) -> ClosedSurface:
    """An ellipsoid as a ``ClosedSurface``: an icosphere scaled by the semi-axes (along the columns of
    ``R_world_ellipsoid``) and placed at ``center_m``. At 4 subdivisions (5120 faces) the facets lie
    within ~0.02 mm of a 20 mm ellipsoid."""
    V, F = icosphere(subdivisions)
    local = V * np.asarray(semi_axes_m, dtype=float)
    world = local @ np.asarray(R_world_ellipsoid, dtype=float).T + np.asarray(center_m, dtype=float)
    return ClosedSurface(world, F, name=name)


def anatomy_lesion(anatomy: Anatomy = DEFAULT_ANATOMY) -> ClosedSurface:
    """The anatomy's lesion ellipsoid as a ``ClosedSurface`` (``Anatomy.lesion_frame``)."""
    R, c = anatomy.lesion_frame()
    return ellipsoid_surface(c, R, np.asarray(anatomy.lesion_semi_axes_m), name="lesion ellipsoid")
