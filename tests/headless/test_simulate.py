"""The shipped seed scenario, run once headless: frames.csv, summary.json and the tracking targets."""

from __future__ import annotations

import ast
import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from workstation.core.state import FRAME_COLUMNS
from workstation.headless import simulate
from workstation.headless.scenario import load_scenario
from workstation.kinematics.snake_physics import SnakePlant

ROOT = Path(__file__).resolve().parents[2]
SEED = ROOT / "assets" / "scenarios" / "seed_lesion.json"
REQUIRED = (
    ["t_s", *(f"q{i}" for i in range(1, 7)), "q_sdm_m"]
    + [f"target_{a}_m" for a in "xyz"]
    + [f"tip_{a}_m" for a in "xyz"]
    + ["rcm_dist_m", "step_us", "status", "phase"]
)


class Run:
    def __init__(self, out: Path, summary, data, plant_callers: set[tuple[str, str]]) -> None:
        self.out = out
        self.summary = summary
        self.data = data
        self.plant_callers = plant_callers
        self.scenario = load_scenario(SEED)
        with (out / "frames.csv").open(newline="") as f:
            reader = csv.reader(f)
            self.header = next(reader)
            rows = list(reader)
        self.cols = {name: [r[i] for r in rows] for i, name in enumerate(self.header)}
        self.json = json.loads((out / "summary.json").read_text())

    def f(self, name: str) -> np.ndarray:
        return np.array([float(x) for x in self.cols[name]])

    def vec(self, prefix: str) -> np.ndarray:
        return np.column_stack([self.f(f"{prefix}_{a}_m") for a in "xyz"])

    @property
    def track(self) -> np.ndarray:
        return np.array(self.cols["phase"]) == "track"


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    out = tmp_path_factory.mktemp("seed_run")
    callers: set[tuple[str, str]] = set()
    real_tip, real_tips = SnakePlant.tip, SnakePlant.tips

    def caller() -> None:
        frame = sys._getframe(2)
        callers.add((Path(frame.f_code.co_filename).name, frame.f_code.co_name))

    def spy(self, q_sdm_m: float):
        caller()
        return real_tip(self, q_sdm_m)

    def spy_many(self, q_sdm_m):
        caller()
        return real_tips(self, q_sdm_m)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SnakePlant, "tip", spy)
        mp.setattr(SnakePlant, "tips", spy_many)
        summary, data = simulate.run(load_scenario(SEED), out)
    return Run(out, summary, data, callers)


def test_outputs_written(run: Run) -> None:
    assert (run.out / "frames.csv").is_file() and (run.out / "summary.json").is_file()
    assert set(REQUIRED) <= set(run.header)
    assert set(FRAME_COLUMNS) <= set(run.header)
    n = run.summary.frames
    assert n > 100
    assert all(len(v) == n for v in run.cols.values())
    assert set(run.json) >= {"tip_error_mean_m", "tip_error_max_m", "rcm_dist_max_m", "cable_min_m", "cable_max_m"}


def test_phases_approach_then_track(run: Run) -> None:
    phases = run.cols["phase"]
    assert set(phases) == {"approach", "track"}
    assert phases[0] == "approach" and phases[-1] == "track"
    first_track = phases.index("track")
    assert all(p == "approach" for p in phases[:first_track])
    assert all(p == "track" for p in phases[first_track:])


def test_time_steps_by_the_period(run: Run) -> None:
    t = run.f("t_s")
    assert t[0] == 0.0
    assert np.allclose(np.diff(t), 1 / run.scenario.rate_hz, rtol=0, atol=1e-12)


def test_summary_agrees_with_frames(run: Run) -> None:
    s = run.json
    err = run.f("tip_error_m")
    tr = run.track
    assert s["frames"] == len(err) and s["track_frames"] == int(tr.sum())
    assert s["tip_error_mean_m"] == pytest.approx(err[tr].mean(), rel=1e-12)
    assert s["tip_error_std_m"] == pytest.approx(err[tr].std(), rel=1e-9)
    assert s["tip_error_max_m"] == pytest.approx(err[tr].max(), rel=1e-12)
    assert s["rcm_dist_max_m"] == pytest.approx(run.f("rcm_dist_m").max(), rel=1e-12)
    assert s["cable_min_m"] == run.f("q_sdm_m").min()
    assert s["cable_max_m"] == run.f("q_sdm_m").max()
    assert s["duration_s"] == pytest.approx(run.f("t_s")[-1], rel=1e-12)
    statuses: dict[str, int] = {}
    for x in run.cols["status"]:
        statuses[x] = statuses.get(x, 0) + 1
    assert s["statuses"] == statuses
    assert s["held_frames"] == sum(v for k, v in statuses.items() if k != "solved")
    # The recorded tip error is |tip − target| of each frame.
    assert np.allclose(np.linalg.norm(run.vec("tip") - run.vec("target"), axis=1), err, rtol=1e-12, atol=1e-18)
    # The returned summary and the written one agree.
    assert run.summary.tip_error_max_m == s["tip_error_max_m"]


def test_tracking_targets(run: Run) -> None:
    err = run.f("tip_error_m")[run.track]
    assert err.mean() <= 1e-4, f"mean tip error {err.mean() * 1e3:.4f} mm"
    assert err.max() <= 1e-3, f"max tip error {err.max() * 1e3:.4f} mm"
    assert run.summary.held_frames == 0
    assert set(run.cols["status"]) == {"solved"}


def test_rcm_and_cable_within_limits_every_frame(run: Run) -> None:
    eps = run.scenario.controller_settings().eps_m
    assert run.f("rcm_dist_m").max() <= eps
    cable = run.f("q_sdm_m")
    assert cable.min() >= 0.0 and cable.max() <= 0.009
    # The path bends the snake: the cable range is actually used.
    assert cable.max() > 1e-3


def test_reference_moves_at_the_scenario_speed(run: Run) -> None:
    sc = run.scenario
    step = sc.speed_m_s / sc.rate_hz
    d = np.linalg.norm(np.diff(run.vec("target"), axis=0), axis=1)
    assert np.all(d <= step * (1 + 1e-9))
    # A chord across a vertex of the (finely sampled, smooth) path is a little shorter than the arc;
    # clearly shorter only where the reference turns from the approach into the path and where it
    # stops at the end of the closed path.
    short = np.flatnonzero(d < step * (1 - 1e-3))
    assert len(short) <= 3, short
    first_track = run.cols["phase"].index("track")
    assert set(short) <= {first_track - 1, first_track, len(d) - 1}, short
    assert d[len(d) // 2] == pytest.approx(step, rel=1e-6)
    # The track reference ends where the closed path started.
    assert np.allclose(run.vec("target")[-1], sc.path_array()[0], atol=1e-12)


def test_controller_never_uses_the_plant(run: Run) -> None:
    # At run time the plant's tip is asked for only by simulate: the reference's origin
    # (plant_tip_world) and the recorded frames (run).
    assert run.plant_callers == {("simulate.py", "plant_tip_world"), ("simulate.py", "run")}
    # Statically: no controller-side module imports snake_physics.
    pkg = ROOT / "workstation"
    sources = [
        *sorted((pkg / "control").rglob("*.py")),
        pkg / "kinematics" / "coupled.py",
        pkg / "kinematics" / "snake.py",
        pkg / "kinematics" / "ur5.py",
    ]
    for src in sources:
        tree = ast.parse(src.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [a.name for a in node.names]
            assert not any("snake_physics" in x for x in names), f"{src.relative_to(ROOT)} imports snake_physics"


def test_controller_import_does_not_load_the_plant() -> None:
    code = (
        "import sys, workstation.control.controller, workstation.control.docking, "
        "workstation.control.workspace; print('workstation.kinematics.snake_physics' in sys.modules)"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


BEFORE = json.loads((ROOT / "tests" / "headless" / "data" / "seed_before.json").read_text())


def test_the_same_results_as_before_the_compiled_step_and_the_closed_form_docking(run: Run) -> None:
    """Within 1e-9 of the run recorded before both (``data/seed_before.json``)."""
    assert run.summary.frames == BEFORE["frames"]
    every = BEFORE["every"]
    np.testing.assert_allclose(run.f("tip_error_m")[::every], BEFORE["tip_error_m"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.f("rcm_dist_m")[::every], BEFORE["rcm_dist_m"], rtol=0, atol=1e-9)
    for key, value in BEFORE["summary"].items():
        assert run.json[key] == pytest.approx(value, abs=1e-9), key
    sc = run.scenario
    docked = simulate.dock(
        simulate.RobotModel(simulate.load_default()),
        np.array(sc.entry.point_m),
        np.array(sc.entry.axis),
        sc.entry.insertion_m,
    )
    np.testing.assert_allclose(docked.q, BEFORE["docked_q"], rtol=0, atol=1e-9)


def test_the_run_replays_what_stepping_again_gives(run: Run) -> None:
    """The frames come from the dry run's steps (``simulate.plan``); a fresh controller stepping from
    each recorded configuration toward the same target commands the next one."""
    sc = run.scenario
    robot = simulate.RobotModel(simulate.load_default())
    ctrl = simulate.Controller(robot, np.array(sc.entry.point_m), np.array(sc.entry.axis), sc.controller_settings())
    qs = np.column_stack([run.f(c) for c in (*(f"q{i}" for i in range(1, 7)), "q_sdm_m")])
    targets = run.vec("target")
    q = np.array(BEFORE["docked_q"])
    for k in range(300):
        res = ctrl.step(q, targets[k], 1 / sc.rate_hz)
        np.testing.assert_allclose(res.q_next, qs[k], rtol=0, atol=1e-10)
        q = qs[k]


def test_summary_table_is_in_millimetres(run: Run) -> None:
    table = run.summary.table()
    assert "seed_lesion" in table
    assert f"{run.summary.tip_error_max_m * 1000:.4f}" in table
    assert math.isfinite(run.summary.step_us_median) and run.summary.step_us_median > 0


def _turn_deg(path: np.ndarray, i: int) -> float:
    u = path[i] - path[i - 1]
    v = path[(i + 1) % len(path)] - path[i]
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v) / float(np.linalg.norm(u) * np.linalg.norm(v))))))


def test_seed_path_has_a_sharp_corner_at_the_first_point() -> None:
    path = load_scenario(SEED).path_array()
    assert _turn_deg(path, 0) >= 30.0


def test_seed_path_is_closed_and_fits_the_7cm_cube() -> None:
    sc = load_scenario(SEED)
    path = sc.path_array()
    assert sc.closed
    assert np.all(path.max(axis=0) - path.min(axis=0) < 0.07)
    # Total turning of a simple closed curve: one full turn, plus what the lesion's curved surface
    # adds out of plane (a closed curve on a sphere-like surface turns more than 360°).
    total = sum(_turn_deg(path, i) for i in range(len(path)))
    assert 300.0 < total < 500.0


def test_path_the_arm_cannot_follow_is_named_before_any_motion() -> None:
    """An entry at the far edge of the range: the tool could reach the path, the UR5 cannot.

    The dry run on the model finds where the tip would lag and names the path point and the
    binding constraints (here the elbow stretched straight) before the simulation moves at all.
    """
    sc = load_scenario(Path(__file__).with_name("data") / "arm_reach_limit.json")
    with pytest.raises(simulate.SimulationError) as err:
        simulate.run(sc)
    msg = str(err.value)
    assert msg.startswith("path_m[") and "cannot follow" in msg and "no motion was started" in msg
    assert "elbow" in msg
    # Forced anyway, it does lag there by more than the limit (the dry run predicted truly).
    summary, _ = simulate.run(sc, allow_lag=True)
    assert summary.tip_error_max_m > 0.5e-3
    assert summary.rcm_dist_max_m <= summary.eps_m
