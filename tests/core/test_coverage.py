"""The coverage grid (``core.coverage``): the swept share against analytic volumes, reset, points
outside, monotone growth, no gaps between the points of a fast tip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workstation.core.coverage import CoverageGrid, coverage_over, unpack_mask
from workstation.core.surface import anatomy_lesion, ellipsoid_surface

AXES = np.array([0.020, 0.016, 0.013])
CENTER = np.array([0.45, 0.10, 0.05])


@pytest.fixture(scope="module")
def big() -> CoverageGrid:
    """A 40 × 32 × 26 mm ellipsoid, turned, at 1 mm voxels."""
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return CoverageGrid(ellipsoid_surface(CENTER, R, AXES), voxel_m=0.001, radius_m=0.002)


def shell_bound(radius_m: float, voxel_m: float) -> float:
    """Largest volume error [m³] of counting voxel centres in a convex body of surface ``4πr²``: the
    centres whose voxels straddle the surface lie within half a voxel diagonal of it."""
    return 4 * math.pi * (radius_m + voxel_m) ** 2 * (math.sqrt(3) / 2 * voxel_m)


def test_inside_voxels_match_the_ellipsoid_volume(big: CoverageGrid) -> None:
    volume = 4 / 3 * math.pi * float(np.prod(AXES))
    counted = big.n_inside * big.voxel_volume_m3
    assert counted == pytest.approx(volume, rel=0.02)  # 1 mm voxels of a 17 cm³ ellipsoid


@pytest.mark.parametrize("radius_m", [0.002, 0.005])
def test_a_sphere_inside_covers_its_analytic_share(big: CoverageGrid, radius_m: float) -> None:
    grid = CoverageGrid.__new__(CoverageGrid)
    grid.__dict__.update(big.__dict__)
    grid._covered = np.zeros(big.shape, dtype=bool)
    grid.n_covered, grid.radius_m = 0, radius_m
    p = CENTER + np.array([0.003, -0.002, 0.001])
    grid.sweep(p)
    share = (4 / 3 * math.pi * radius_m**3) / (4 / 3 * math.pi * float(np.prod(AXES)))
    err = (shell_bound(radius_m, grid.voxel_m) + shell_bound(float(AXES.min()), grid.voxel_m)) / (
        4 / 3 * math.pi * float(np.prod(AXES))
    )
    assert grid.fraction == pytest.approx(share, abs=err)
    assert grid.n_covered * grid.voxel_volume_m3 == pytest.approx(4 / 3 * math.pi * radius_m**3, rel=0.15)
    # every covered centre is within the radius, every inside centre within it is covered
    d = np.linalg.norm(grid.centres_m(np.ones(grid.shape, dtype=bool)) - p, axis=1).reshape(grid.shape)
    assert np.array_equal(grid.covered, (d <= radius_m) & grid.inside)


def test_a_segment_covers_its_capsule_without_gaps(big: CoverageGrid) -> None:
    """Two points 20 mm apart (a jump of a fast tip between two sweeps) cover the whole capsule."""
    grid = CoverageGrid(anatomy_lesion(), voxel_m=0.001, radius_m=0.002)
    surf = anatomy_lesion()
    c = surf.vertices.mean(axis=0)
    a, b = c - np.array([0.010, 0.0, 0.0]), c + np.array([0.010, 0.0, 0.0])
    grid.sweep(np.array([a, b]))
    P = grid.centres_m(np.ones(grid.shape, dtype=bool))
    t = np.clip((P - a) @ (b - a) / float((b - a) @ (b - a)), 0, 1)
    d = np.linalg.norm(P - (a + t[:, None] * (b - a)), axis=1).reshape(grid.shape)
    assert np.array_equal(grid.covered, (d <= 0.002) & grid.inside)
    capsule = math.pi * 0.002**2 * 0.020 + 4 / 3 * math.pi * 0.002**3
    assert grid.n_covered * grid.voxel_volume_m3 == pytest.approx(capsule, rel=0.1)
    # The same two points as spheres only (the segment left out as a jump) cover far less.
    grid.reset()
    grid.sweep(np.array([a, b]), max_step_m=0.005)
    ends = (np.linalg.norm(P - a, axis=1) <= 0.002) | (np.linalg.norm(P - b, axis=1) <= 0.002)
    assert np.array_equal(grid.covered, ends.reshape(grid.shape) & grid.inside)


def test_reset_empties(big: CoverageGrid) -> None:
    grid = CoverageGrid(anatomy_lesion())
    c = anatomy_lesion().vertices.mean(axis=0)
    grid.sweep(np.array([c, c + 0.004]))
    assert grid.n_covered > 0 and grid.fraction > 0
    v = grid.version
    grid.reset()
    assert grid.n_covered == 0 and grid.fraction == 0.0 and not grid.covered.any()
    assert grid.version > v


def test_points_outside_cover_nothing_inside() -> None:
    surf = anatomy_lesion()
    grid = CoverageGrid(surf)
    c = surf.vertices.mean(axis=0)
    far = c + np.array([[0.03, 0.0, 0.0], [0.03, 0.01, 0.0], [0.0, 0.0, -0.03], [1.0, 1.0, 1.0]])
    assert grid.sweep(far) == 0
    # just outside the wall: a radius reaches in, but only inside voxels are ever covered
    top = surf.vertices[np.argmax(surf.vertices[:, 2])] + np.array([0.0, 0.0, 0.0015])
    grid.sweep(top)
    assert grid.n_covered > 0 and not np.any(grid.covered & ~grid.inside)
    grid.reset()
    grid.sweep(top + np.array([0.0, 0.0, 0.003]))  # farther than the radius: nothing
    assert grid.n_covered == 0


def test_growth_is_monotone_and_packs() -> None:
    surf = anatomy_lesion()
    grid = CoverageGrid(surf)
    rng = np.random.default_rng(3)
    c = surf.vertices.mean(axis=0)
    walk = c + np.cumsum(rng.normal(0, 0.0008, (400, 3)), axis=0)
    before = grid.covered
    last = 0.0
    for k in range(0, 400, 13):
        grid.sweep(walk[k : k + 14])  # overlapping batches, as the tracker sweeps
        now = grid.covered
        assert np.all(now >= before) and grid.fraction >= last
        assert grid.n_covered == int(now.sum())
        before, last = now, grid.fraction
    assert 0.0 < grid.fraction <= 1.0
    assert np.array_equal(unpack_mask(grid.packed(), grid.shape), grid.covered)


def test_a_path_point_by_point_equals_its_batched_counts() -> None:
    """``sweep_counts`` (``simulate``'s column, batched) gives what sweeping each step alone gives."""
    surf = anatomy_lesion()
    rng = np.random.default_rng(7)
    c = surf.vertices.mean(axis=0)
    walk = c + np.cumsum(rng.normal(0, 0.0006, (300, 3)), axis=0)
    walk[150:] += np.array([0.006, 0.0, 0.0])  # one fast step too
    one, batched = CoverageGrid(surf), CoverageGrid(surf)
    by_one = [one.sweep(walk[:1])] + [one.sweep(walk[k - 1 : k + 1]) for k in range(1, len(walk))]
    counts = batched.sweep_counts(walk)
    assert counts.tolist() == by_one and np.array_equal(one.covered, batched.covered)
    fractions, grid = coverage_over(surf, walk)
    assert fractions[-1] == grid.fraction == one.fraction and np.all(np.diff(fractions) >= 0)


def test_bad_input_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match="voxel_m"):
        CoverageGrid(anatomy_lesion(), voxel_m=0.0)
    with pytest.raises(ValueError, match="radius_m"):
        CoverageGrid(anatomy_lesion(), radius_m=-1.0)
    with pytest.raises(ValueError, match="shape"):
        CoverageGrid(anatomy_lesion()).sweep(np.zeros((4, 2)))
