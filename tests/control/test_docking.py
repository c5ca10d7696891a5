"""Docking: the straight shaft through the entry, the snake straight, within joint limits."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from workstation.control.docking import DockingError, _flange_pose, _score, dock
from workstation.kinematics import ur5
from workstation.kinematics.coupled import RobotModel, ToolGeometry
from workstation.kinematics.snake import load_default

ROBOT = RobotModel(load_default())


def _assert_docked(robot: RobotModel, q: np.ndarray, r: np.ndarray, n: np.ndarray, insertion: float) -> None:
    assert q.shape == (7,)
    assert q[6] == 0.0
    assert np.all(q[:6] >= ur5.Q_MIN_RAD) and np.all(q[:6] <= ur5.Q_MAX_RAD)
    st = robot.state(q)
    assert np.linalg.norm(st.p_snakebase - (r + insertion * n)) <= 1e-9
    assert np.linalg.norm(st.axis - n) <= 1e-8
    # So the RCM point is on the shaft axis, ``insertion`` before the snake base.
    cp = robot.closest_point(st, r)
    assert cp.distance_m <= 1e-9
    assert cp.s == pytest.approx(robot.tool.shaft_len_m - insertion, abs=1e-9)
    # Straight snake: the tip is on the shaft axis beyond the base, up to the fitted model's error at
    # q_sdm = 0 (its p_x(0) is ~20 µm, not 0).
    assert np.linalg.norm(np.cross(st.p_tip - st.p_snakebase, n)) <= 1e-4
    assert float((st.p_tip - st.p_snakebase) @ n) > 0.03


def test_dock_on_the_seed_entry(seed) -> None:
    res = seed.docked
    _assert_docked(seed.robot, res.q, seed.r, seed.n, seed.insertion_m)
    assert res.position_error_m <= 1e-9
    assert res.axis_error_rad <= 1e-8
    assert res.score >= 0.05


def _random_entries(count: int, rng_seed: int = 2024) -> list[tuple[np.ndarray, np.ndarray]]:
    """Entries 0.35–0.65 m from the base z axis, 5 cm below to 25 cm above the base, axes within
    35° of straight down (uniform on the spherical cap)."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for _ in range(count):
        rad, phi, h = rng.uniform(0.35, 0.65), rng.uniform(-math.pi, math.pi), rng.uniform(-0.05, 0.25)
        c = rng.uniform(math.cos(math.radians(35)), 1.0)
        az = rng.uniform(-math.pi, math.pi)
        s = math.sqrt(1 - c * c)
        out.append(
            (
                np.array([rad * math.cos(phi), rad * math.sin(phi), h]),
                np.array([s * math.cos(az), s * math.sin(az), -c]),
            )
        )
    return out


def test_random_entries_mostly_dock() -> None:
    # Docking takes about a millisecond per entry. The previous (least-squares) docking docked 73 of
    # these 80 and failed on the same 7 (all beyond the arm's reach with the 0.30 m actuation unit).
    entries = _random_entries(80)
    docked = 0
    failures = []
    for r, n in entries:
        try:
            res = dock(ROBOT, r, n, 0.04)
        except DockingError as exc:
            assert str(exc) and "\n" not in str(exc)
            failures.append(str(exc))
            continue
        docked += 1
        _assert_docked(ROBOT, res.q, r, n, 0.04)
    assert docked >= 73, failures


REFERENCE = json.loads((Path(__file__).parent / "data" / "dock_reference.json").read_text())["entries"]


def _elbow_height_m(q: np.ndarray) -> float:
    return float(ur5.axes_and_flange(q[:6]).o[2, 2])


@pytest.mark.parametrize("ref", REFERENCE, ids=[r["name"] for r in REFERENCE])
def test_closed_form_docking_matches_the_previous_solver(ref: dict) -> None:
    """Against the previous (least-squares) docking on the same entries: docks where it docked and
    fails where it failed; the same score (the closed form sees all 8 branches, the seeds found the
    best too); the same pose, up to 2π on a joint, or the mirrored branch of the same score with
    the higher elbow (the previous solver broke such ties by rounding)."""
    r, n = np.array(ref["point_m"]), np.array(ref["axis"])
    if "error" in ref:
        with pytest.raises(DockingError):
            dock(ROBOT, r, n, ref["insertion_m"])
        return
    res = dock(ROBOT, r, n, ref["insertion_m"])
    _assert_docked(ROBOT, res.q, r / 1.0, n / np.linalg.norm(n), ref["insertion_m"])
    old = np.array(ref["q"])
    assert res.score == pytest.approx(ref["score"], abs=1e-7)  # the previous one converged to ~1e-8 rad
    same = np.abs([math.remainder(float(d), 2 * math.pi) for d in res.q - old]).max() < 1e-6
    if not same:
        assert _elbow_height_m(res.q) > _elbow_height_m(old)
    if ref["name"] == "seed_lesion":
        assert np.abs(res.q - old).max() < 1e-12  # the seed scenario docks exactly as before


def test_equal_scores_go_to_elbow_up_then_wrist_positive(seed) -> None:
    # The seed entry's branches: the elbow and the wrist flips come in pairs of equal score.
    flange = seed.r + (seed.insertion_m - seed.robot.tool.flange_to_snakebase_m) * seed.n
    cands = []
    for s in ur5.inverse(_flange_pose(flange, seed.n)):
        q = np.append(s.q, 0.0)
        q[5] = 0.0
        cands.append((_score(q[:6]), _elbow_height_m(q), q[4] > 0))
    best = max(c[0] for c in cands)
    tied = [c for c in cands if c[0] > best - 1e-9]
    assert len(tied) >= 2  # a real tie to break
    res = seed.docked
    assert res.score == pytest.approx(best, abs=1e-12)
    assert _elbow_height_m(res.q) == pytest.approx(max(c[1] for c in tied), abs=1e-12)
    assert res.q[4] > 0


def test_out_of_reach_entry_is_rejected_with_a_reason() -> None:
    with pytest.raises(DockingError, match="out of reach") as info:
        dock(ROBOT, np.array([1.5, 0.0, 0.1]), np.array([0.0, 0.0, -1.0]), 0.04)
    assert "[1.5, 0.0, 0.1]" in str(info.value)


@pytest.mark.parametrize(
    ("point", "axis"),
    [
        ([0.45, 0.1, 0.1], [0.0, 0.0, 0.0]),
        ([0.45, 0.1, 0.1], [np.nan, 0.0, -1.0]),
        ([0.45, 0.1, 0.1], [0.0, np.inf, -1.0]),
        ([np.nan, 0.1, 0.1], [0.0, 0.0, -1.0]),
        ([0.45, 0.1], [0.0, 0.0, -1.0]),
        ([0.45, 0.1, 0.1], [0.0, -1.0]),
    ],
)
def test_bad_entry_raises(point, axis) -> None:
    with pytest.raises(DockingError, match="entry"):
        dock(ROBOT, np.array(point), np.array(axis), 0.04)


_TOOL = ToolGeometry()


@pytest.mark.parametrize(
    "insertion",
    [0.0, _TOOL.shaft_margin_m - 1e-4, _TOOL.shaft_len_m - _TOOL.shaft_margin_m + 1e-4, 0.2, -0.01, math.nan],
)
def test_insertion_outside_the_shaft_range_raises(seed, insertion: float) -> None:
    with pytest.raises(DockingError, match="insertion"):
        dock(seed.robot, seed.r, seed.n, insertion)
