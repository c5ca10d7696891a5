"""``core.surface``: signed distance and nearest points of closed meshes, both paths, and the checks."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.core.surface import ClosedSurface, SurfaceError, ellipsoid_surface, icosphere

R_SPHERE = 0.02


@pytest.fixture(scope="module")
def sphere() -> ClosedSurface:
    return ellipsoid_surface(np.zeros(3), np.eye(3), [R_SPHERE] * 3)


@pytest.fixture(scope="module")
def sphere_numpy(monkeypatch_module: pytest.MonkeyPatch) -> ClosedSurface:
    monkeypatch_module.setenv("WORKSTATION_JIT", "0")
    s = ellipsoid_surface(np.zeros(3), np.eye(3), [R_SPHERE] * 3)
    assert not s.compiled
    return s


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


def cube(half: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned cube: 8 vertices, 12 outward faces."""
    V = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    F = np.array(
        [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1)]
        + [(2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    )
    return V, F


def cube_sd(P: np.ndarray, half: float = 0.01) -> np.ndarray:
    """Exact signed distance of an axis-aligned cube."""
    q = np.abs(P) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return outside + np.minimum(np.max(q, axis=1), 0.0)


def test_sphere_distances_and_normals(sphere: ClosedSurface) -> None:
    """Against the exact sphere: within the facets' sag (~0.02 mm at 20 mm); normals radial."""
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.03, 0.03, (2000, 3))
    c = sphere.closest(P)
    exact = np.linalg.norm(P, axis=1) - R_SPHERE
    assert np.max(np.abs(c.distance_m - exact)) < 3e-5
    clear = np.abs(exact) > 3e-5  # beyond the facets' sag the sign is the sphere's
    assert np.all(np.sign(c.distance_m[clear]) == np.sign(exact[clear]))
    radial = P / np.linalg.norm(P, axis=1)[:, None]
    assert np.min(np.einsum("ij,ij->i", c.normal, radial)) > 0.99
    # The nearest points lie on the surface (their own distance is 0).
    assert np.max(np.abs(sphere.signed_distance(c.point_m))) < 1e-12


def test_cube_is_exact_at_faces_edges_and_vertices() -> None:
    """A cube's signed distance is known exactly everywhere, including the regions of its edges and
    corners, where only the pseudonormals give the right sign."""
    s = ClosedSurface(*cube())
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.02, 0.02, (3000, 3))
    np.testing.assert_allclose(s.signed_distance(P), cube_sd(P), atol=1e-15)
    # Just inside and just outside a corner and an edge.
    corners = ([0.00999, 0.00999, 0.00999], [0.01001, 0.01001, 0.01001], [0.0, 0.01001, 0.01001])
    for p in (*corners, [0.0, 0.00999, 0.0095]):
        assert s.signed_distance(np.array(p))[0] == pytest.approx(cube_sd(np.array([p]))[0], abs=1e-15)


def test_numpy_path_equals_the_compiled_one(sphere: ClosedSurface, sphere_numpy: ClosedSurface) -> None:
    rng = np.random.default_rng(3)
    P = rng.uniform(-0.03, 0.03, (500, 3))
    a, b = sphere.closest(P), sphere_numpy.closest(P)
    np.testing.assert_allclose(a.distance_m, b.distance_m, atol=1e-15)
    np.testing.assert_allclose(a.point_m, b.point_m, atol=1e-15)
    np.testing.assert_allclose(a.normal, b.normal, atol=1e-12)
    for p in P[:50]:
        na, nb = (
            sphere.nearby(p, 0.002, 4, math.cos(math.radians(5))),
            sphere_numpy.nearby(p, 0.002, 4, math.cos(math.radians(5))),
        )
        np.testing.assert_allclose(na.distance_m, nb.distance_m, atol=1e-15)
        np.testing.assert_allclose(na.normal, nb.normal, atol=1e-12)


def l_prism() -> ClosedSurface:
    """The L-shaped polygon (−1,−1), (1,−1), (1,0), (0,0), (0,1), (−1,1) cm, extruded over z ∈ [−1, 1] cm:
    its edge at the origin is concave (the walls y = 0, x > 0 and x = 0, y > 0 meet there)."""
    xy = np.array([(-1, -1), (1, -1), (1, 0), (0, 0), (0, 1), (-1, 1)], dtype=float) * 0.01
    V = np.vstack([np.column_stack([xy, np.full(6, -0.01)]), np.column_stack([xy, np.full(6, 0.01)])])
    fan = [(0, i, i + 1) for i in range(1, 5)]  # the L is star-shaped from vertex 0
    F = [(a + 6, b + 6, c + 6) for a, b, c in fan] + [(a, c, b) for a, b, c in fan]
    for i in range(6):
        j = (i + 1) % 6
        F += [(i, j, j + 6), (i, j + 6, i + 6)]
    return ClosedSurface(V, np.array(F), name="L prism")


def test_nearby_gives_one_entry_per_wall_of_a_concave_corner() -> None:
    """Inside the L near its concave edge both walls are within reach, 45° apart at the point, so
    both come back; near a flat wall far from corners, one does."""
    s = l_prism()
    cos5 = math.cos(math.radians(5))
    near = s.nearby(np.array([0.001, -0.001, 0.0]), 0.002, 4, cos5)
    assert len(near.distance_m) >= 2
    assert near.distance_m[0] == pytest.approx(-0.001, abs=1e-12)
    np.testing.assert_allclose(near.normal[0], (0.0, 1.0, 0.0), atol=1e-12)
    assert near.distance_m[1] == pytest.approx(-math.sqrt(2) * 0.001, abs=1e-12)
    assert float(near.normal[0] @ near.normal[1]) < cos5
    flat = s.nearby(np.array([-0.005, -0.009, 0.0]), 0.0005, 4, cos5)
    assert len(flat.distance_m) == 1
    assert flat.distance_m[0] == pytest.approx(-0.001, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    st.tuples(*[st.floats(-0.03, 0.03) for _ in range(3)]),
    st.tuples(*[st.floats(0.005, 0.02) for _ in range(3)]),
)
def test_ellipsoid_sign_matches_the_implicit_equation(p: tuple[float, float, float], axes: tuple[float, ...]) -> None:
    """Away from the wall (where the facets' sag could flip it), inside iff Σ (x_i / a_i)² < 1."""
    s = ellipsoid_surface(np.zeros(3), np.eye(3), np.array(axes), subdivisions=3)
    x = np.array(p)
    level = float(np.sum((x / np.array(axes)) ** 2))
    sd = float(s.signed_distance(x)[0])
    if abs(sd) > 2e-4:
        assert (sd < 0) == (level < 1.0)


def test_inward_mesh_is_turned_outward() -> None:
    V, F = cube()
    s = ClosedSurface(V, F[:, [0, 2, 1]])
    assert s.signed_distance(np.zeros(3))[0] == pytest.approx(-0.01)
    assert s.volume_m3 == pytest.approx(8e-6)


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda V, F: (V, F[:-1]), "not watertight"),
        (lambda V, F: (V, np.vstack([F, F[:1]])), "same orientation"),
        (lambda V, F: (V, np.vstack([F[:6], F[6:][:, [0, 2, 1]]])), "same orientation"),
        (lambda V, F: (V * 1000.0, F), "millimetres"),
        (lambda V, F: (V, F[:0]), "empty"),
        (lambda V, F: (np.where(np.arange(8)[:, None] == 3, np.nan, V), F), "non-finite"),
        (lambda V, F: (V, F + 10), "indices"),
    ],
)
def test_bad_meshes_are_refused_in_one_line(mutate, fragment: str) -> None:
    V, F = cube()
    with pytest.raises(SurfaceError, match=fragment) as info:
        ClosedSurface(*mutate(V, F))
    assert "\n" not in str(info.value)


def test_icosphere_is_closed_and_round() -> None:
    V, F = icosphere(2)
    assert len(F) == 20 * 4**2
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0)
    ClosedSurface(V * 0.01, F)  # validates: closed, consistently wound, outward


def test_pickles_as_its_mesh(sphere: ClosedSurface) -> None:
    s = pickle.loads(pickle.dumps(sphere))
    p = np.array([[0.001, 0.002, 0.019]])
    assert s.signed_distance(p)[0] == sphere.signed_distance(p)[0]
