"""``simulate`` in a world: honest frames, the wall, docking by hand, tip feedback in the loop, and a
controller side that sees nothing of the world but what it measures."""

from __future__ import annotations

import copy
import gc
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from workstation.core import COVERAGE_COLUMN, FRAME_COLUMNS, WORLD_COLUMNS
from workstation.headless import parse_scenario, random_scenario, simulate
from workstation.headless.scenario import load_scenario
from workstation.kinematics import RobotModel, load_default
from workstation.kinematics import snake_world as snake_world_module
from workstation.kinematics import world as world_module
from workstation.kinematics.world import World

ROOT = Path(__file__).resolve().parents[2]
SEED = ROOT / "assets" / "scenarios" / "seed_lesion.json"
SEED_DATA = json.loads(SEED.read_text())
REGISTRATION = {"offset_m": [-0.0004, 0.0003, 0.0002], "rotation_deg": [0.2, 0.3, -0.1]}


def scenario(world: Any = None, **entry: float) -> Any:
    d = copy.deepcopy(SEED_DATA)
    if world is not None:
        d["world"] = world
    d["entry"].update(entry)
    return parse_scenario(d)


@pytest.fixture(scope="module")
def ideal() -> tuple[Any, dict[str, np.ndarray]]:
    return simulate.run(load_scenario(SEED))


@pytest.fixture(scope="module")
def registered() -> tuple[Any, dict[str, np.ndarray]]:
    """A world with only a registration error and no sensor."""
    return simulate.run(scenario({"registration": REGISTRATION}))


@pytest.fixture(scope="module")
def realistic() -> tuple[Any, dict[str, np.ndarray]]:
    return simulate.run(scenario("realistic"))


def _vec(data: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([data[f"{prefix}_{a}_m"] for a in "xyz"])


def test_an_error_free_world_closes_the_loop_on_the_ideal_run(ideal, tmp_path: Path) -> None:
    s0, d0 = ideal
    """With no error in it, the closed loop gives the open-loop run's figures: the reference starts at
    the model's tip (all the controller knows) instead of the plant's, 1.6 µm apart, so frames differ
    by that much, the figures by less than 0.01 µm."""
    s, d = simulate.run(scenario({"seed": 5}), tmp_path)
    track = d0["phase"] == "track"
    assert np.max(np.abs(d["tip_error_m"] - d0["tip_error_m"])[track]) < 2e-6
    assert abs(s.tip_error_mean_m - s0.tip_error_mean_m) < 1e-8 and abs(s.tip_error_max_m - s0.tip_error_max_m) < 1e-7
    assert np.allclose(d["true_rcm_dist_m"], d["rcm_dist_m"], rtol=0, atol=1e-12)
    assert s.wall_contact_frames == 0 and s.failures == []
    header = (tmp_path / "frames.csv").read_text().splitlines()[0].split(",")
    assert header == [*FRAME_COLUMNS, *WORLD_COLUMNS, COVERAGE_COLUMN]  # the lesion's coverage appended last
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored["world"]["seed"] == 5 and stored["wall_contact_frames"] == 0


def test_without_a_world_the_frames_and_summary_are_todays(ideal, tmp_path: Path) -> None:
    simulate.run(load_scenario(SEED), tmp_path)
    assert (tmp_path / "frames.csv").read_text().splitlines()[0].split(",") == [*FRAME_COLUMNS, COVERAGE_COLUMN]
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert not {"world", "wall_contact_frames", "feedback", "failures"} & set(stored)
    assert ideal[0].tip_error_mean_m == pytest.approx(0.0250e-3, abs=0.00005e-3)


def test_frames_hold_the_true_target_and_the_true_tip(registered) -> None:
    """The controller tracks the path where it believes it is; the frames say where it truly is."""
    s, d = registered
    w = World(
        world_module.WorldSpec(registration=world_module.RigidError(**REGISTRATION)), load_scenario(SEED).cup_center_m()
    )
    target, tip, model = _vec(d, "target"), _vec(d, "tip"), _vec(d, "model_tip")
    believed = np.array([w.anatomy_point(p) for p in target])
    track = d["phase"] == "track"
    # The model tip follows the believed path, the true target is displaced from it by the registration.
    assert np.max(np.linalg.norm(model[track] - believed[track], axis=1)) < 0.1e-3
    shift = np.linalg.norm(target - believed, axis=1)
    assert np.all(shift[track] > 0.3e-3)
    assert np.allclose(d["tip_error_m"], np.linalg.norm(tip - target, axis=1), rtol=0, atol=1e-15)
    assert s.tip_error_mean_m > 0.3e-3  # the registration error shows in the true tip error


def test_docking_registers_the_hole_in_the_truth(registered) -> None:
    _, d = registered
    sc = load_scenario(SEED)
    w = World(world_module.WorldSpec(registration=world_module.RigidError(**REGISTRATION)), sc.cup_center_m())
    believed = np.asarray(sc.entry.point_m)
    assert float(np.linalg.norm(w.true_point(believed) - believed)) > 0.4e-3  # the hole is not where believed
    assert d["true_rcm_dist_m"][0] < 1e-5  # yet the true shaft starts through the true hole
    assert np.max(d["true_rcm_dist_m"]) < 0.5e-3


def test_wall_contact_is_counted_flagged_and_fails_the_run(tmp_path: Path) -> None:
    """A tool mounted 2 mm off along the shaft, docked without pivoting: the shaft pivots about the
    wrong depth and hits the wall."""
    s, d = simulate.run(scenario({"tool_mount": {"offset_m": [0.0, 0.0, 0.002]}}, pivot_poses=0), tmp_path)
    contact = d["true_rcm_dist_m"] > 1e-3
    assert contact.sum() > 100
    assert np.array_equal(d["wall_contact"], contact.astype(int))
    assert s.wall_contact_frames == int(contact.sum())
    assert s.failures and "wall contact" in s.failures[0]
    assert "FAILED" in s.table() and "wall contact" in s.table()
    assert json.loads((tmp_path / "summary.json").read_text())["failures"] == s.failures


def _teardrop_3(**entry: Any) -> Any:
    d = random_scenario(3)
    assert d["name"] == "random_teardrop_3"
    d["entry"].update(entry)
    d["world"] = "realistic"
    return parse_scenario(d)


def test_pivoting_at_docking_keeps_the_true_shaft_off_the_wall() -> None:
    """The example world on ``random_teardrop_3`` (paths tilt the shaft 41°): registering the hole
    where the nominal model puts the shaft (1.4 mm beside the true hole) touches the wall; the pivot
    calibration (8 poses at 30°) gives the controller the hole and the tool's offset, and the true
    shaft stays well inside the 1 mm clearance."""
    off, d_off = simulate.run(_teardrop_3(pivot_poses=0))
    assert off.wall_contact_frames and off.wall_contact_frames > 500 and off.pivot is None
    s, d = simulate.run(_teardrop_3())
    assert s.wall_contact_frames == 0 and s.failures == []
    assert s.true_rcm_dist_max_m is not None and s.true_rcm_dist_max_m < 0.7e-3
    assert s.pivot is not None and s.pivot["poses"] == 9 and s.pivot["residual_max_m"] < 0.6e-3
    assert d["true_rcm_dist_m"][0] < 0.3e-3  # the calibrated model's hole is near the true one from the start
    assert s.tip_error_mean_m <= 0.2e-3 and s.tip_error_max_m <= 0.6e-3


def test_the_controller_keeps_the_shaft_within_eps_less_the_uncertainty(ideal) -> None:
    eps, u = 1e-3, 0.8e-3
    assert ideal[0].rcm_dist_max_m > eps - u  # the path uses more than ε − u when it may
    for world in (None, {"seed": 1}):
        s, d = simulate.run(scenario(world, uncertainty_m=u))
        assert np.max(d["rcm_dist_m"]) <= eps - u + 1e-9
        assert s.tip_error_max_m < 0.1e-3  # and still follows the path


@pytest.mark.parametrize("jit", ["1", "0"], ids=["compiled", "numpy"])
def test_em_feedback_in_the_example_world_beats_the_2017_result(jit: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WORKSTATION_JIT", jit)
    s, d = simulate.run(scenario("realistic"))
    assert s.tip_error_mean_m <= 0.2e-3 and s.tip_error_max_m <= 0.6e-3
    assert s.wall_contact_frames == 0
    assert s.feedback is not None and s.feedback["sensor"] == "em" and s.feedback["samples_rejected"] == 0
    off, _ = simulate.run(scenario("realistic"), feedback=False)
    assert off.tip_error_mean_m > 5 * s.tip_error_mean_m  # the world matters: the model alone is far off
    assert off.feedback is not None and off.feedback["sensor"] == "none"


def test_sensor_columns_hold_the_samples_and_nan_between(realistic) -> None:
    _, d = realistic
    sensed = _vec(d, "sensor_tip")
    have = ~np.isnan(sensed[:, 0])
    assert np.array_equal(have, ~np.isnan(sensed).any(axis=1))
    assert have.mean() == pytest.approx(40 / 125, abs=0.01)  # 40 Hz samples in 125 Hz periods
    # EM: the tip in the anatomy's frame, 0.25 mm noise, 20 ms old: near the true tip.
    sc = load_scenario(SEED)
    w = World(world_module.REALISTIC, sc.cup_center_m())
    true_anatomy = np.array([w.anatomy_point(p) for p in _vec(d, "tip")])
    gap = np.linalg.norm(sensed[have] - true_anatomy[have], axis=1)
    assert 0.2e-3 < np.median(gap) < 0.6e-3


def test_when_the_sensor_stops_the_run_says_so_and_tracks_the_model(realistic) -> None:
    world = {
        "preset": "realistic",
        "sensor": {"kind": "em", "noise_m": 0.00025, "rate_hz": 40, "latency_s": 0.02, "stop_s": 6.0},
    }
    s, d = simulate.run(scenario(world))
    fb = d["feedback"]
    t = d["t_s"]
    assert set(fb[t < 5.9]) == {"sensor"} and set(fb[t > 6.4]) == {"stale"}
    assert s.feedback is not None and s.feedback["states"]["stale"] > 1000
    assert "frames without (model only)" in s.table()
    late = (t > 9.0) & (d["phase"] == "track")
    assert np.mean(d["tip_error_m"][late]) > 3 * realistic[0].tip_error_mean_m  # back to the model's error


def test_outliers_are_rejected_in_the_loop() -> None:
    world = {
        "preset": "realistic",
        "sensor": {"kind": "em", "noise_m": 0.00025, "rate_hz": 40, "latency_s": 0.02, "outlier_rate": 0.05},
    }
    s, _ = simulate.run(scenario(world))
    assert s.feedback is not None and 15 < s.feedback["samples_rejected"] < 60
    assert s.tip_error_mean_m <= 0.2e-3 and s.tip_error_max_m <= 0.6e-3


# -- the controller never reads the world -------------------------------------------------------------
class _Recording:
    """A world run's plant side, recording what the controller side read from it."""

    def __init__(self, io: Any) -> None:
        self.io = io
        self.reads: list[tuple[np.ndarray, list[Any]]] = []

    def read(self, k: int, t_s: float):
        q, samples = self.io.read(k, t_s)
        self.reads.append((np.array(q), list(samples)))
        return q, samples

    def command(self, k: int, t_s: float, q: np.ndarray, dt: float) -> None:
        self.io.command(k, t_s, q, dt)


class _Replay:
    """Measurements played back with no world anywhere."""

    def __init__(self, reads: list[tuple[np.ndarray, list[Any]]]) -> None:
        self.reads = reads
        self.commands: list[np.ndarray] = []

    def read(self, k: int, t_s: float):
        return self.reads[k]

    def command(self, k: int, t_s: float, q: np.ndarray, dt: float) -> None:
        self.commands.append(np.array(q))


def test_the_controller_side_is_a_function_of_what_it_measures(monkeypatch: pytest.MonkeyPatch) -> None:
    """Replaying a world run's measurements (joints, cable, sensor samples) to a fresh controller
    side, with no world in the process, gives the same commands bit for bit: nothing else reached it."""
    recorders: list[_Recording] = []
    sides: list[Any] = []
    real_side, real_loop = simulate.controller_side, simulate.close_loop

    def spy_side(*args: Any, **kw: Any) -> Any:
        sides.append((args, kw))
        return real_side(*args, **kw)

    def spy_loop(side: Any, io: Any, dt: float) -> Any:
        rec = _Recording(io)
        recorders.append(rec)
        return real_loop(side, rec, dt)

    monkeypatch.setattr(simulate, "controller_side", spy_side)
    monkeypatch.setattr(simulate, "close_loop", spy_loop)
    sc = scenario("realistic")
    _, data = simulate.run(sc)
    (args, _), rec = sides[0], recorders[0]
    q_docked, pivot_q = args[2], args[7]
    assert pivot_q.shape == (9, 7)  # the docked pose and 8 pivoted ones, as the encoders read them
    replay = _Replay(rec.reads)
    side = real_side(
        RobotModel(load_default()),
        load_scenario(SEED).model_copy(update={"world": None}),
        q_docked,
        None,
        "anatomy",
        pivot_q=pivot_q,
    )
    out = real_loop(side, replay, 1.0 / sc.rate_hz)
    q_cmd = np.column_stack([data[f"q{i}"] for i in range(1, 7)] + [data["q_sdm_m"]])
    assert np.array_equal(out.q_cmd, q_cmd)


def test_no_world_object_is_reachable_from_the_controller_side(monkeypatch: pytest.MonkeyPatch) -> None:
    sides: list[Any] = []
    real_side = simulate.controller_side

    def spy_side(*args: Any, **kw: Any) -> Any:
        sides.append(real_side(*args, **kw))
        return sides[-1]

    monkeypatch.setattr(simulate, "controller_side", spy_side)
    simulate.run(scenario("realistic"))
    world_types = tuple(
        v
        for m in (world_module, snake_world_module)
        for v in vars(m).values()
        if isinstance(v, type) and v.__module__ == m.__name__
    )
    assert World in world_types and snake_world_module.WorldSnake in world_types
    seen: set[int] = set()
    stack: list[Any] = [sides[0]]
    visited = 0
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, type | type(math)):
            continue
        seen.add(id(obj))
        visited += 1
        assert not isinstance(obj, world_types), f"the controller side holds a {type(obj).__name__}"
        stack.extend(gc.get_referents(obj))
    assert visited > 100  # the walk did reach into the controller, its model and the correction
