"""The reference generators: rate-limited goal following and approach + arc-length path following."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.control.reference import PathReference, toward
from workstation.control.trajectory import Polyline

T = 1.0 / 125.0
V = 0.01


def test_toward_moves_at_most_the_step_and_lands_on_the_goal() -> None:
    p = np.array([0.0, 0.0, 0.0])
    goal = np.array([0.003, 0.004, 0.0])  # 5 mm away
    nxt = toward(p, goal, 0.001)
    assert np.linalg.norm(nxt - p) == pytest.approx(0.001, rel=1e-12)
    np.testing.assert_allclose(np.cross(nxt - p, goal - p), 0.0, atol=1e-15)  # straight toward the goal
    last = toward(goal - [0.0, 0.0005, 0.0], goal, 0.001)
    np.testing.assert_array_equal(last, goal)  # within one step: exactly the goal
    assert last is not goal


def _square() -> Polyline:
    return Polyline.through(np.array([[0.01, 0, 0], [0.02, 0, 0], [0.02, 0.01, 0], [0.01, 0.01, 0]]), closed=True)


def test_path_reference_approaches_then_follows_at_the_speed() -> None:
    line = _square()
    ref = PathReference(np.zeros(3), line, V, T)
    t_a = 0.01 / V
    assert ref.approach_s == pytest.approx(t_a)
    assert ref.end_period == int(np.ceil((0.01 + 0.04) / V / T - 1e-9))
    np.testing.assert_array_equal(ref.at(0).point_m, np.zeros(3))
    pts = [ref.at(n) for n in range(ref.end_period + 1)]
    phases = [p.phase for p in pts]
    n_a = phases.index("track")
    assert set(phases[:n_a]) == {"approach"} and set(phases[n_a:]) == {"track"}
    assert n_a * T >= t_a > (n_a - 1) * T
    for n, p in enumerate(pts):  # the formula of the module docstring
        t = n * T
        want = ref.approach.at(V * t) if t < t_a else line.at(V * (t - t_a))
        np.testing.assert_array_equal(p.point_m, want)
        assert p.s_m == (0.0 if t < t_a else min(V * (t - t_a), line.length_m))
    steps = np.linalg.norm(np.diff([p.point_m for p in pts], axis=0), axis=1)
    assert steps.max() <= V * T * (1 + 1e-9)  # never faster than v, also across the corners
    np.testing.assert_allclose(steps[: n_a - 1], V * T, rtol=1e-9)  # along the approach: exactly v
    np.testing.assert_allclose(pts[-1].point_m, line.points[0], atol=1e-12)  # closed: back at the start


def test_path_reference_advances_only_when_told() -> None:
    line = Polyline.through(np.array([[0.0, 0.0, 0.0], [0.004, 0.0, 0.0]]))
    ref = PathReference(np.array([0.0, -0.002, 0.0]), line, V, T)
    assert ref.n == 0 and not ref.done and ref.progress == 0.0
    first = ref.next_point()
    np.testing.assert_array_equal(first.point_m, ref.at(1).point_m)
    np.testing.assert_array_equal(ref.next_point().point_m, first.point_m)  # not advanced: the same point
    progress = []
    while not ref.done:
        ref.advance()
        progress.append(ref.progress)
    assert ref.n == ref.end_period
    assert progress[-1] == 1.0 and np.all(np.diff(progress) >= 0)
    # the approach (2 mm of 6 mm: the first 25 periods) does not count as progress
    assert progress[:24] == [0.0] * 24 and 0.0 < progress[30] < 1.0
    # 2 mm approach + 4 mm path at 10 mm/s: 0.6 s = 75 periods
    assert 74 <= ref.end_period <= 76


def test_path_reference_from_the_path_start_has_no_approach() -> None:
    line = Polyline.through(np.array([[0.0, 0.0, 0.0], [0.004, 0.0, 0.0]]))
    ref = PathReference(line.points[0], line, V, T)
    assert ref.approach_s == 0.0
    p = ref.next_point()
    assert p.phase == "track" and p.s_m == pytest.approx(V * T)
    np.testing.assert_allclose(p.point_m, [V * T, 0.0, 0.0], rtol=1e-12)


def test_path_reference_rejects_a_speed_that_is_not_positive() -> None:
    line = _square()
    for v in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="speed"):
            PathReference(np.zeros(3), line, v, T)


@pytest.mark.parametrize("closed", [True, False])
def test_at_many_is_at_of_each_period(closed: bool) -> None:
    line = Polyline.through(np.array([[0.0, 0, 0], [0.01, 0, 0], [0.01, 0.01, 0], [0.01, 0.01, 0.0]]), closed=closed)
    ref = PathReference(np.array([-0.004, 0.002, 0.001]), line, 0.005, 1 / 125)
    n = ref.end_period + 5  # past the end: clamped
    points, phases, arcs = ref.at_many(n)
    for k in range(n):
        p = ref.at(k)
        np.testing.assert_array_equal(points[k], p.point_m)
        assert phases[k] == p.phase and arcs[k] == p.s_m
    np.testing.assert_array_equal(Polyline.through(np.zeros((1, 3))).at_many(np.array([0.0, 1.0])), np.zeros((2, 3)))
