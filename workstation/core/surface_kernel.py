"""``core.surface``'s queries compiled with numba: a uniform grid of candidate faces, then the exact
nearest point of each candidate (the same regions and pseudonormals as the NumPy path).

``build_grid`` lists, per cell of side ``h``, every face whose bounding box grown by ``band``
touches the cell: a point whose nearest face is within ``band`` finds it among its cell's
candidates. A point farther than that (or outside the grid) is answered by all faces, pruned by
bounding spheres: of clusters of ``CLUSTER`` faces (consecutive in Morton order), then of each
face (``|p − centroid| − radius`` bounds its distance from below, ``|p − centroid|`` from above).
Compiled once per signature and cached in ``__pycache__`` (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from workstation.core.types import FloatArray

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")

#: Faces per cluster of the far search.
CLUSTER = 32


@_jit
def build_grid(lo: FloatArray, hi: FloatArray, origin: FloatArray, h: float, dims: np.ndarray, band: float) -> tuple:
    """``(start, faces)``: CSR lists of candidate faces per cell (cell id ``(i·ny + j)·nz + k``).

    ``lo``, ``hi``: per-face bounding boxes [m], shape (F, 3) each."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    n_f = lo.shape[0]
    rng = np.empty((n_f, 6), dtype=np.int64)
    counts = np.zeros(nx * ny * nz + 1, dtype=np.int64)
    for f in range(n_f):
        for d in range(3):
            n_d = dims[d]
            i0 = int(math.floor((lo[f, d] - band - origin[d]) / h))
            i1 = int(math.floor((hi[f, d] + band - origin[d]) / h))
            rng[f, 2 * d] = min(max(i0, 0), n_d - 1)
            rng[f, 2 * d + 1] = min(max(i1, 0), n_d - 1)
        for i in range(rng[f, 0], rng[f, 1] + 1):
            for j in range(rng[f, 2], rng[f, 3] + 1):
                for k in range(rng[f, 4], rng[f, 5] + 1):
                    counts[(i * ny + j) * nz + k + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    out = np.empty(start[-1], dtype=np.int64)
    for f in range(n_f):
        for i in range(rng[f, 0], rng[f, 1] + 1):
            for j in range(rng[f, 2], rng[f, 3] + 1):
                for k in range(rng[f, 4], rng[f, 5] + 1):
                    c = (i * ny + j) * nz + k
                    out[fill[c]] = f
                    fill[c] += 1
    return start, out


@_jit
def _closest(px: float, py: float, pz: float, f: int, a: FloatArray, ab: FloatArray, ac: FloatArray) -> tuple:
    """Nearest point of face ``f`` to ``p``: ``(cx, cy, cz, feature)`` (0–2 vertex, 3–5 edge ab/bc/ca, 6 face)."""
    ax, ay, az = a[f, 0], a[f, 1], a[f, 2]
    bx, by, bz = ab[f, 0], ab[f, 1], ab[f, 2]
    cx, cy, cz = ac[f, 0], ac[f, 1], ac[f, 2]
    qx, qy, qz = px - ax, py - ay, pz - az
    d1 = bx * qx + by * qy + bz * qz
    d2 = cx * qx + cy * qy + cz * qz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 0
    bb = bx * bx + by * by + bz * bz
    bc = bx * cx + by * cy + bz * cz
    cc = cx * cx + cy * cy + cz * cz
    d3 = d1 - bb
    d4 = d2 - bc
    if d3 >= 0.0 and d4 <= d3:
        return ax + bx, ay + by, az + bz, 1
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * bx, ay + t * by, az + t * bz, 3
    d5 = d1 - bc
    d6 = d2 - cc
    if d6 >= 0.0 and d5 <= d6:
        return ax + cx, ay + cy, az + cz, 2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * cx, ay + t * cy, az + t * cz, 5
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        s = 1.0 - t
        return ax + s * bx + t * cx, ay + s * by + t * cy, az + s * bz + t * cz, 4
    inv = 1.0 / (va + vb + vc)
    s = vb * inv
    t = vc * inv
    return ax + s * bx + t * cx, ay + s * by + t * cy, az + s * bz + t * cz, 6


@_jit
def _signed(
    px: float,
    py: float,
    pz: float,
    f: int,
    feature: int,
    cx: float,
    cy: float,
    cz: float,
    faces: np.ndarray,
    N: FloatArray,
    EN: FloatArray,
    VN: FloatArray,
    out: FloatArray,
) -> None:
    """``out = (sd, cx, cy, cz, gx, gy, gz)``: signed distance to face ``f`` and the gradient direction."""
    if feature == 6:
        nx, ny, nz = N[f, 0], N[f, 1], N[f, 2]
    elif feature >= 3:
        e = feature - 3
        nx, ny, nz = EN[f, e, 0], EN[f, e, 1], EN[f, e, 2]
    else:
        v = faces[f, feature]
        nx, ny, nz = VN[v, 0], VN[v, 1], VN[v, 2]
    wx, wy, wz = px - cx, py - cy, pz - cz
    d = math.sqrt(wx * wx + wy * wy + wz * wz)
    sign = 1.0 if wx * nx + wy * ny + wz * nz > 0.0 else -1.0
    out[0] = sign * d
    out[1], out[2], out[3] = cx, cy, cz
    if d > 1e-12:
        out[4], out[5], out[6] = sign * wx / d, sign * wy / d, sign * wz / d
    else:
        out[4], out[5], out[6] = nx, ny, nz


@_jit
def query(
    p: FloatArray,
    delta: float,
    k_max: int,
    cos_distinct: float,
    cap: float,
    a: FloatArray,
    ab: FloatArray,
    ac: FloatArray,
    faces: np.ndarray,
    N: FloatArray,
    EN: FloatArray,
    VN: FloatArray,
    cen: FloatArray,
    rad: FloatArray,
    clu: FloatArray,
    clu_faces: np.ndarray,
    origin: FloatArray,
    h: float,
    dims: np.ndarray,
    band: float,
    start: np.ndarray,
    cell_faces: np.ndarray,
    cell_sign: np.ndarray,
    out: FloatArray,
) -> int:
    """Up to ``k_max`` faces within ``d* + delta`` of ``p``, nearest first, each kept only if its gradient
    direction differs from every kept one's (cosine below ``cos_distinct``): rows of ``out`` (k_max, 7)
    are ``(sd, c, gradient)``. Row 0 is the nearest face (the signed distance). Returns the count.

    A point in a cell with no candidate (farther than ``band`` from every face) is answered at once
    when ``cap ≤ band``: one row ``(±cap, p, 0)``, the sign the cell's (``cell_sign``, ±1)."""
    px, py, pz = p[0], p[1], p[2]
    ix = int(math.floor((px - origin[0]) / h))
    iy = int(math.floor((py - origin[1]) / h))
    iz = int(math.floor((pz - origin[2]) / h))
    n_all = faces.shape[0]
    c0, c1 = 0, 0
    use_grid = 0 <= ix < dims[0] and 0 <= iy < dims[1] and 0 <= iz < dims[2]
    idx = np.empty(0, dtype=np.int64)
    if use_grid:
        cell = (ix * dims[1] + iy) * dims[2] + iz
        c0, c1 = start[cell], start[cell + 1]
        if c1 == c0 and cap <= band and cell_sign[cell] != 0:
            out[0, 0] = cell_sign[cell] * cap
            out[0, 1], out[0, 2], out[0, 3] = px, py, pz
            out[0, 4], out[0, 5], out[0, 6] = 0.0, 0.0, 0.0
            return 1
    best = np.inf
    n_c = c1 - c0
    dist = np.empty(max(n_c, 1))
    if use_grid and n_c > 0:
        for i in range(n_c):
            f = cell_faces[c0 + i]
            cx, cy, cz, _ = _closest(px, py, pz, f, a, ab, ac)
            d = math.sqrt((px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2)
            dist[i] = d
            if d < best:
                best = d
    if not (best + delta <= band):  # not sure the cell holds every face that close: all faces
        # A face's distance is at least |p − centroid| − radius and at most |p − centroid| (the
        # centroid is on it): only faces whose lower bound beats the best upper bound are solved.
        use_grid = False
        n_clu = clu.shape[0]
        dc = np.empty(n_clu)
        ub = np.inf
        for c in range(n_clu):
            d = math.sqrt((px - clu[c, 0]) ** 2 + (py - clu[c, 1]) ** 2 + (pz - clu[c, 2]) ** 2)
            dc[c] = d
            if d + clu[c, 3] < ub:
                ub = d + clu[c, 3]
        idx = np.empty(n_all, dtype=np.int64)
        n_c = 0
        for c in range(n_clu):
            if dc[c] - clu[c, 3] > ub + delta:
                continue
            for j in range(c * CLUSTER, min((c + 1) * CLUSTER, n_all)):
                f = clu_faces[j]
                d = math.sqrt((px - cen[f, 0]) ** 2 + (py - cen[f, 1]) ** 2 + (pz - cen[f, 2]) ** 2)
                if d < ub:
                    ub = d
                if d - rad[f] <= ub + delta:
                    idx[n_c] = f
                    n_c += 1
        dist = np.empty(n_c)
        best = np.inf
        for i in range(n_c):
            cx, cy, cz, _ = _closest(px, py, pz, idx[i], a, ab, ac)
            d = math.sqrt((px - cx) ** 2 + (py - cy) ** 2 + (pz - cz) ** 2)
            dist[i] = d
            if d < best:
                best = d
    row = np.empty(7)
    if k_max == 1:  # the nearest face only: no sort
        i = int(np.argmin(dist[:n_c]))
        f = cell_faces[c0 + i] if use_grid else idx[i]
        cx, cy, cz, feature = _closest(px, py, pz, f, a, ab, ac)
        _signed(px, py, pz, f, feature, cx, cy, cz, faces, N, EN, VN, row)
        out[0, :] = row
        return 1
    order = np.argsort(dist[:n_c])
    n = 0
    for j in range(n_c):
        i = order[j]
        if dist[i] > best + delta or n >= k_max:
            break
        f = cell_faces[c0 + i] if use_grid else idx[i]
        cx, cy, cz, feature = _closest(px, py, pz, f, a, ab, ac)
        _signed(px, py, pz, f, feature, cx, cy, cz, faces, N, EN, VN, row)
        keep = True
        for m in range(n):
            if row[4] * out[m, 4] + row[5] * out[m, 5] + row[6] * out[m, 6] >= cos_distinct:
                keep = False
                break
        if keep:
            out[n, :] = row
            n += 1
    return n
