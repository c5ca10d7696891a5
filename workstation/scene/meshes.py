"""Meshes of the scene: the anatomy (trimesh, from ``core.anatomy``'s geometry) and the snake's tube
(arrays whose faces stay fixed, so the scene can update the vertices in place)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import trimesh
from numpy.typing import NDArray

from workstation.core import DEFAULT_ANATOMY, Anatomy, FloatArray

#: Tube cross-section vertices of the snake mesh.
TUBE_SIDES = 12


def cup_mesh(anatomy: Anatomy = DEFAULT_ANATOMY, step_deg: float = 1.5) -> trimesh.Trimesh:
    """The cup as a hemispherical shell with the screw holes cut, in the world frame [m].

    Built on a latitude/longitude grid in the cup frame (latitude 0 = the rim, 90° = the pole):
    an outer surface of radius ``R_o = D/2``, an inner one of ``R_o − t`` and the rim band
    between them. A grid cell is left out when its center direction lies within the hole's
    angular radius ``asin(r_hole / R_mid)`` of a hole axis, so each hole is an 8 mm opening
    (edges resolved to ``step_deg``).
    """
    r_out = anatomy.cup_outer_diameter_m / 2
    r_in = r_out - anatomy.cup_thickness_m
    r_mid = 0.5 * (r_out + r_in)
    n_lat = max(2, int(round(90.0 / step_deg)))
    n_lon = max(8, int(round(360.0 / step_deg)))
    lat = np.radians(np.linspace(0.0, 90.0, n_lat + 1))
    lon = np.radians(np.linspace(0.0, 360.0, n_lon, endpoint=False))
    LA, LO = np.meshgrid(lat, lon, indexing="ij")  # (n_lat+1, n_lon)
    dirs = np.stack([np.cos(LA) * np.cos(LO), np.cos(LA) * np.sin(LO), np.sin(LA)], axis=-1)
    n_grid = dirs.shape[0] * dirs.shape[1]
    verts_cup = np.concatenate([r_out * dirs.reshape(-1, 3), r_in * dirs.reshape(-1, 3)])

    def vid(i: int, j: int, inner: bool) -> int:
        return (n_grid if inner else 0) + i * n_lon + (j % n_lon)

    hole_dirs = []
    for lat_h, lon_h in anatomy.holes_deg:
        la, lo = math.radians(lat_h), math.radians(lon_h)
        hole_dirs.append((math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)))
    cos_alpha = math.cos(math.asin(min(1.0, anatomy.hole_diameter_m / 2 / r_mid)))
    H = np.array(hole_dirs)
    faces: list[tuple[int, int, int]] = []
    for i in range(n_lat):
        for j in range(n_lon):
            la_c, lo_c = 0.5 * (lat[i] + lat[i + 1]), lon[j] + 0.5 * (lon[1] - lon[0])
            d = np.array([math.cos(la_c) * math.cos(lo_c), math.cos(la_c) * math.sin(lo_c), math.sin(la_c)])
            if H.size and float(np.max(H @ d)) > cos_alpha:
                continue
            a, b, c, e = vid(i, j, False), vid(i, j + 1, False), vid(i + 1, j + 1, False), vid(i + 1, j, False)
            faces += [(a, b, c), (a, c, e)]  # outer: normals outward
            a, b, c, e = vid(i, j, True), vid(i, j + 1, True), vid(i + 1, j + 1, True), vid(i + 1, j, True)
            faces += [(a, c, b), (a, e, c)]  # inner: normals toward the center
    for j in range(n_lon):  # the rim band at latitude 0
        a, b, c, e = vid(0, j, False), vid(0, j + 1, False), vid(0, j + 1, True), vid(0, j, True)
        faces += [(a, c, b), (a, e, c)]
    verts_world = verts_cup @ anatomy.R_world_cup.T + np.asarray(anatomy.cup_center_m)
    mesh = trimesh.Trimesh(vertices=verts_world, faces=np.array(faces), process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def lesion_mesh(anatomy: Anatomy = DEFAULT_ANATOMY, subdivisions: int = 3) -> trimesh.Trimesh:
    """The lesion ellipsoid in the world frame [m] (an icosphere scaled by the semi-axes)."""
    R, c = anatomy.lesion_frame()
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    local = sphere.vertices * np.asarray(anatomy.lesion_semi_axes_m)
    return trimesh.Trimesh(vertices=local @ R.T + c, faces=sphere.faces, process=False)


def tube_mesh(frames: FloatArray, radius_m: float, sides: int = TUBE_SIDES) -> tuple[FloatArray, NDArray[np.int32]]:
    """Vertices and faces of a tube around backbone frames ``T_base_k`` (K, 4, 4), in the base frame.

    Ring k has ``sides`` vertices at ``p_k + r (cos φ x_k + sin φ y_k)``; quads between rings and
    a fan cap at each end. Faces depend only on (K, sides), so the mesh can be updated in place.
    Returns vertices (K·sides + 2, 3) [m] and faces (int32).
    """
    K = frames.shape[0]
    phi = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    x = frames[:, :3, 0]
    y = frames[:, :3, 1]
    p = frames[:, :3, 3]
    ring = p[:, None, :] + radius_m * (c[None, :, None] * x[:, None, :] + s[None, :, None] * y[:, None, :])
    verts = np.concatenate([ring.reshape(-1, 3), p[:1], p[-1:]])
    return verts, _tube_faces(K, sides)


@lru_cache(maxsize=8)
def _tube_faces(K: int, sides: int) -> NDArray[np.int32]:
    """Faces of ``tube_mesh`` (cached: they depend only on the sizes; read-only)."""
    faces = []
    for k in range(K - 1):
        for j in range(sides):
            a, b = k * sides + j, k * sides + (j + 1) % sides
            faces += [(a, b, b + sides), (a, b + sides, a + sides)]
    c0, c1 = K * sides, K * sides + 1
    last = (K - 1) * sides
    for j in range(sides):
        faces.append((c0, (j + 1) % sides, j))
        faces.append((c1, last + j, last + (j + 1) % sides))
    out = np.array(faces, dtype=np.int32)
    out.flags.writeable = False
    return out


def ray_hit_mesh(
    vertices: FloatArray, faces: NDArray[np.integer], origin_m: FloatArray, direction: FloatArray
) -> FloatArray | None:
    """First point where the ray ``origin + t · direction`` (t ≥ 0) meets a triangle mesh [m]
    (Möller–Trumbore on all faces at once); None if it misses."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces)
    o = np.asarray(origin_m, dtype=float)
    d = np.asarray(direction, dtype=float)
    a, e1, e2 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = np.einsum("ij,ij->i", s, p) * inv
    qv = np.cross(s, e1)
    v = (qv @ d) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t >= 0.0)
    if not np.any(hit):
        return None
    return o + float(np.min(t[hit])) * d
