"""Pieces of the surgeon's view without a browser: clicks on a lesion mesh, jog messages, view axes."""

from __future__ import annotations

import numpy as np

from workstation.core import DEFAULT_ANATOMY
from workstation.core.anatomy import ray_hit_lesion
from workstation.scene.front import parse_jog
from workstation.scene.jog import view_axes
from workstation.scene.meshes import lesion_mesh, ray_hit_mesh
from workstation.scene.views import VIEW_NAMES, views


def test_a_click_hits_the_mesh_where_the_ray_meets_it() -> None:
    mesh = lesion_mesh(DEFAULT_ANATOMY, subdivisions=4)
    R, c = DEFAULT_ANATOMY.lesion_frame()
    origin, direction = c - 0.2 * R[:, 2], R[:, 2]
    hit = ray_hit_mesh(mesh.vertices, mesh.faces, origin, direction)
    exact = ray_hit_lesion(origin, direction)
    assert hit is not None and exact is not None
    assert float(np.linalg.norm(hit - exact)) < 2e-4  # the icosphere's facets
    assert float(np.linalg.norm(np.cross(hit - origin, direction))) < 1e-12  # on the ray
    assert ray_hit_mesh(mesh.vertices, mesh.faces, origin, -direction) is None  # pointing away: no hit
    # a dented (non-convex) mesh: the first wall along the ray, not the ellipsoid
    V = mesh.vertices.copy()
    near = np.argmin(np.linalg.norm(V - exact, axis=1))
    V[near] += 0.004 * direction  # push the vertex the ray meets toward the inside
    dented = ray_hit_mesh(V, mesh.faces, origin, direction)
    assert dented is not None and float((dented - exact) @ direction) > 1e-3


def test_jog_messages_are_parsed_and_clipped() -> None:
    assert parse_jog('{"jog": [1, -0.5, 0]}') == (1.0, -0.5, 0.0)
    assert parse_jog('{"jog": [5, -9, 0.25]}') == (1.0, -1.0, 0.25)
    for bad in ('{"jog": [1, 2]}', '{"jog": "x"}', "{not json", '{"jog": [NaN, 0, 0]}', '{"other": 1}', "[1]"):
        assert parse_jog(bad) is None, bad


def test_view_axes_are_right_handed_and_the_views_differ() -> None:
    axes = view_axes(np.array([0.0, -1.0, 0.5]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-12)
    assert np.allclose(np.cross(axes[0], axes[1]), -axes[2])  # right × up = toward the camera
    assert axes[1][2] > 0.0 and abs(axes[0][2]) < 1e-12  # up is up, right is horizontal
    h = DEFAULT_ANATOMY.holes()[DEFAULT_ANATOMY.lesion_hole]
    _, c = DEFAULT_ANATOMY.lesion_frame()
    vs = views(DEFAULT_ANATOMY, np.asarray(h.point_m), np.asarray(h.axis), c)
    assert set(vs) == set(VIEW_NAMES)
    pos = [v.position for v in vs.values()]
    assert min(float(np.linalg.norm(a - b)) for i, a in enumerate(pos) for b in pos[i + 1 :]) > 0.02
