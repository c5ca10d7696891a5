"""Polyline arc length and the tool's workspace check before motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workstation.control.trajectory import Polyline
from workstation.control.workspace import ToolWorkspace, Unreachable

SQUARE = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.01, 0.02, 0.0], [0.0, 0.02, 0.0]])


def test_open_polyline_arc_length() -> None:
    pl = Polyline.through(SQUARE)
    assert len(pl.points) == 4
    assert pl.cumlen == pytest.approx([0.0, 0.01, 0.03, 0.04], abs=1e-15)
    assert pl.length_m == pytest.approx(0.04, abs=1e-15)


def test_closed_polyline_adds_the_closing_segment_once() -> None:
    pl = Polyline.through(SQUARE, closed=True)
    assert len(pl.points) == 5
    assert np.array_equal(pl.points[-1], SQUARE[0])
    assert pl.length_m == pytest.approx(0.06, abs=1e-15)
    # Already closed: no second copy of the first vertex.
    again = Polyline.through(pl.points, closed=True)
    assert len(again.points) == 5 and again.length_m == pytest.approx(0.06, abs=1e-15)


def test_at_clamps_and_hits_vertices() -> None:
    pl = Polyline.through(SQUARE, closed=True)
    assert np.array_equal(pl.at(-1.0), SQUARE[0])
    assert np.array_equal(pl.at(0.0), SQUARE[0])
    assert np.array_equal(pl.at(pl.length_m + 1.0), SQUARE[0])
    for i, s in enumerate(pl.cumlen):
        assert np.allclose(pl.at(float(s)), pl.points[i], atol=1e-15)
    assert np.allclose(pl.at(0.005), [0.005, 0.0, 0.0], atol=1e-15)
    assert np.allclose(pl.at(0.02), [0.01, 0.01, 0.0], atol=1e-15)
    assert np.allclose(pl.at(0.055), [0.0, 0.005, 0.0], atol=1e-15)  # on the closing segment
    # at() returns a copy: changing it does not change the polyline.
    p = pl.at(0.0)
    p[0] = 1.0
    assert pl.points[0, 0] == 0.0


def test_segment_index() -> None:
    pl = Polyline.through(SQUARE)
    assert pl.segment_index(-1.0) == 0
    assert pl.segment_index(0.0) == 0
    assert pl.segment_index(0.009) == 0
    assert pl.segment_index(0.01) == 1
    assert pl.segment_index(0.035) == 2
    assert pl.segment_index(1.0) == 2  # clamped to the last segment


def test_single_point_polyline() -> None:
    pl = Polyline.through(np.array([[1.0, 2.0, 3.0]]))
    assert pl.length_m == 0.0
    assert np.array_equal(pl.at(0.5), [1.0, 2.0, 3.0])


@pytest.mark.parametrize("bad", [np.zeros((3, 2)), np.zeros(3), np.zeros((0, 3))])
def test_polyline_rejects_bad_shapes(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        Polyline.through(bad)


@settings(max_examples=50, deadline=None)
@given(
    pts=st.lists(st.tuples(*(st.floats(-1, 1) for _ in range(3))), min_size=2, max_size=8),
    f=st.floats(0, 1),
)
def test_at_lies_on_the_polyline_at_the_right_distance(pts, f: float) -> None:
    pl = Polyline.through(np.array(pts))
    s = f * pl.length_m
    p = pl.at(s)
    i = pl.segment_index(s)
    a, b = pl.points[i], pl.points[i + 1]
    # On segment i, at distance s − cumlen[i] from its start.
    assert np.linalg.norm(p - a) + np.linalg.norm(b - p) == pytest.approx(np.linalg.norm(b - a), abs=1e-12)
    if pl.cumlen[i + 1] > pl.cumlen[i]:
        assert np.linalg.norm(p - a) == pytest.approx(s - pl.cumlen[i], abs=1e-12)


# ---------------------------------------------------------------------------------------------
# Workspace


@pytest.fixture(scope="module")
def workspace(seed) -> ToolWorkspace:
    return ToolWorkspace(seed.robot.snake, seed.robot.tool, seed.r, seed.n, math.radians(seed.settings.entry_cone_deg))


def test_seed_path_is_reachable(seed, workspace: ToolWorkspace) -> None:
    assert workspace.check_path(seed.scenario.path_array()) == []
    assert workspace.rho_min < workspace.rho_max


def test_far_point_is_flagged_with_index_and_beyond(seed, workspace: ToolWorkspace) -> None:
    path = seed.scenario.path_array()[:3].copy()
    path[1] = seed.r + 0.3 * seed.n
    bad = workspace.check_path(path)
    assert [b.index for b in bad] == [1]
    assert isinstance(bad[0], Unreachable)
    assert "beyond" in bad[0].reason
    assert bad[0].position_m == pytest.approx(tuple(path[1]))
    assert str(bad[0]).startswith("path_m[1] = (")


def test_point_behind_the_entry_is_flagged(seed, workspace: ToolWorkspace) -> None:
    behind = seed.r - 0.06 * seed.n  # within the tool's radial reach, but outside the body
    assert workspace.rho_min < 0.06 < workspace.rho_max
    why = workspace.why_unreachable(behind)
    assert why is not None and "entry cone" in why
    # The same distance straight along the axis is fine.
    assert workspace.why_unreachable(seed.r + 0.06 * seed.n) is None


def test_point_too_close_to_the_rcm_is_flagged(seed, workspace: ToolWorkspace) -> None:
    why = workspace.why_unreachable(seed.r + 0.01 * seed.n)
    assert why is not None and "closer" in why


def test_check_path_returns_indices_in_order(seed, workspace: ToolWorkspace) -> None:
    good = seed.scenario.path_array()[0]
    path = np.array([good, seed.r + 0.3 * seed.n, good, seed.r - 0.06 * seed.n, seed.r + 0.5 * seed.n, good])
    bad = workspace.check_path(path)
    assert [b.index for b in bad] == [1, 3, 4]
