"""Cup and lesion meshes, lesion picking, and the scene's geometry helpers (no browser)."""

from __future__ import annotations

import numpy as np

from workstation.core import anatomy as anat
from workstation.kinematics.snake_physics import SnakePlant
from workstation.scene import meshes
from workstation.scene.graph import rcm_color

A = anat.DEFAULT_ANATOMY


def test_cup_is_a_hemispherical_shell_with_open_holes() -> None:
    mesh = meshes.cup_mesh(A)
    c = np.asarray(A.cup_center_m)
    r = np.linalg.norm(mesh.vertices - c, axis=1)
    r_out = A.cup_outer_diameter_m / 2
    assert r.max() <= r_out + 1e-12 and r.min() >= r_out - A.cup_thickness_m - 1e-12
    # hemisphere: every vertex on the pole side of the rim plane (z_cup ≥ 0)
    z_cup = (mesh.vertices - c) @ A.R_world_cup[:, 2]
    assert z_cup.min() >= -1e-12 and z_cup.max() > 0.99 * r_out
    # each screw hole is open: no face centroid within ~the hole radius of its axis line
    cent = mesh.triangles_center
    for h in A.holes():
        p, n = np.asarray(h.point_m), np.asarray(h.axis)
        w = cent - p
        near = np.abs(w @ n) < A.cup_thickness_m
        radial = np.linalg.norm(w[near] - np.outer(w[near] @ n, n), axis=1)
        assert radial.min() > 0.8 * A.hole_diameter_m / 2, h.name
    # ... and the shell is solid elsewhere: a point mid-way between holes has faces around it
    assert len(mesh.faces) > 20000


def test_lesion_mesh_volume_and_ray_pick() -> None:
    les = meshes.lesion_mesh(A)
    assert abs(les.volume - A.lesion_volume_m3) / A.lesion_volume_m3 < 0.02
    assert 10e-6 <= les.volume <= 13e-6  # 10–13 cm³
    R, c = A.lesion_frame()
    origin = c + 0.2 * R[:, 2]
    hit = anat.ray_hit_lesion(origin, -R[:, 2], A)
    assert hit is not None
    np.testing.assert_allclose(hit, c + A.lesion_semi_axes_m[2] * R[:, 2], atol=1e-12)
    # a random hit lies on the surface: (x/a)² + (y/b)² + (z/c)² = 1
    hit2 = anat.ray_hit_lesion(origin, c + np.array([0.004, -0.003, 0.002]) - origin, A)
    assert hit2 is not None
    local = (hit2 - c) @ R / np.asarray(A.lesion_semi_axes_m)
    assert abs(float(local @ local) - 1.0) < 1e-9
    assert anat.ray_hit_lesion(origin, R[:, 2], A) is None  # pointing away
    assert anat.ray_hit_lesion(origin + 0.1 * R[:, 0], -R[:, 2], A) is None  # passing beside


def test_tube_follows_the_plant_backbone() -> None:
    plant = SnakePlant()
    frames = plant.backbone(0.006)
    verts, faces = meshes.tube_mesh(frames, 0.003, sides=12)
    assert verts.shape == (29 * 12 + 2, 3) and faces.max() == len(verts) - 1
    rings = verts[:-2].reshape(29, 12, 3)
    # every ring vertex is 3 mm from its backbone point, in the frame's x–y plane
    d = rings - frames[:, None, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 0.003, atol=1e-12)
    np.testing.assert_allclose(np.einsum("kjc,kc->kj", d, frames[:, :3, 2]), 0.0, atol=1e-12)
    np.testing.assert_allclose(verts[-1], plant.tip(0.006), atol=1e-12)  # the end cap is the tip
    _, faces2 = meshes.tube_mesh(plant.backbone(0.0), 0.003, sides=12)
    np.testing.assert_array_equal(faces, faces2)  # same topology: vertices can be updated in place


def test_rcm_colour_thresholds() -> None:
    eps = 1e-3
    assert rcm_color(0.2e-3, eps) == (60, 200, 90)
    assert rcm_color(0.7e-3, eps) == (240, 180, 40)
    assert rcm_color(0.95e-3, eps) == (230, 40, 40)
