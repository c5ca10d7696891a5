"""The RCM on the flexible part (``ControllerSettings.rcm_on_snake_m``): docking with the snake partly
outside the hole, following a path the straight-shaft RCM cannot reach, the true (plant) RCM distance
within ε every period, the switch between shaft and snake without a jump, and the reach it gains."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from workstation.control import ControllerSettings, ToolWorkspace
from workstation.headless.scenario import ScenarioError, parse_scenario
from workstation.headless.simulate import SimulationError, run
from workstation.kinematics import RobotModel, load_default

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "scenarios"
SEED = json.loads((ASSETS / "seed_lesion.json").read_text())
L_SHAFT = 0.09


def _frame() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r = np.asarray(SEED["entry"]["point_m"])
    n = np.asarray(SEED["entry"]["axis"])
    n /= np.linalg.norm(n)
    x = np.cross((0.0, 0.0, 1.0), n)
    x /= np.linalg.norm(x)
    return r, n, x, np.cross(n, x)


def _scenario(path: list[list[float]], insertion: float, on_snake: float | None, closed: bool) -> dict:
    data = copy.deepcopy(SEED)
    data.update(name="rcm_on_snake", path_m=path, closed=closed)
    data["entry"]["insertion_m"] = insertion
    if on_snake is not None:
        data["controller"] = {"rcm_on_snake_m": on_snake}
    return data


def _loop(depth: float = 0.027, radius: float = 0.006) -> list[list[float]]:
    """A circle 27 mm beyond the hole, 6 mm round its axis: 27.7 mm from the RCM, nearer than the
    33 mm the tool reaches with the RCM on the straight shaft."""
    r, n, x, y = _frame()
    return [
        (r + depth * n + radius * (math.cos(a) * x + math.sin(a) * y)).tolist()
        for a in np.linspace(0, 2 * math.pi, 60, endpoint=False)
    ]


def test_docked_partly_outside_it_follows_a_path_the_shaft_rcm_cannot_reach() -> None:
    """10 mm of the snake outside the hole at docking; the loop is followed with the RCM on the bending
    part all along (s beyond the straight shaft), the plant's backbone within ε of the RCM point every
    period, and tracking as on the shaft."""
    summary, data = run(parse_scenario(_scenario(_loop(), -0.01, 0.02, True)))
    track = data["phase"] == "track"
    assert summary.held_frames == 0
    assert float(data["rcm_dist_m"].max()) <= 1e-3  # ε, measured on the plant's backbone
    assert float(data["rcm_dist_m"].max()) < 2e-4  # in fact well inside it
    assert float(data["shaft_s_m"][track].min()) > L_SHAFT + 0.005  # 5 mm and more onto the snake
    assert summary.tip_error_mean_m < 5e-5
    # With the RCM on the straight shaft the same loop is refused before any motion.
    with pytest.raises(ScenarioError, match="rcm_on_snake_m"):
        parse_scenario(_scenario(_loop(), -0.01, None, True))
    with pytest.raises(SimulationError, match="closer than the tool's nearest reach"):
        run(parse_scenario(_scenario(_loop(), 0.004, None, True)))


def test_the_constraint_moves_between_shaft_and_snake_without_a_jump() -> None:
    """A line from 50 mm beyond the hole in to 25 mm and back out: the RCM crosses from the straight
    shaft onto the snake and back; no held step, the true RCM distance within ε, and the joint motion
    across the crossings no larger than elsewhere."""
    r, n, x, _ = _frame()
    path = [(r + d * n + 0.006 * x).tolist() for d in (0.05, 0.026, 0.05)]
    summary, data = run(parse_scenario(_scenario(path, 0.01, 0.02, False)))
    s = data["shaft_s_m"]
    crossings = np.flatnonzero(np.diff(np.sign(s - L_SHAFT)) != 0)
    assert len(crossings) == 2
    assert summary.held_frames == 0
    assert float(data["rcm_dist_m"].max()) <= 1e-3
    q = np.column_stack([data[f"q{i}"] for i in range(1, 7)])
    step = np.abs(np.diff(np.diff(q, axis=0), axis=0)).max(axis=1)  # change of the joint velocity
    near = np.zeros(len(step), bool)
    for k in crossings:
        near[max(k - 3, 0) : k + 3] = True
    assert float(step[near].max()) <= float(step[~near].max())
    err = data["tip_error_m"][data["phase"] == "track"]
    assert float(err.max()) < 1e-4


def test_reach_gained_over_the_irregular_lesion() -> None:
    """The share of the shipped irregular lesion (1 mm voxels) the tool can reach through the hole:
    91 % with the RCM on the straight shaft (its near part is closer than the 35 mm snake), all but
    0.01 % with the RCM allowed 10 mm onto the snake, all of it at 20 mm."""
    from workstation.headless.scenario import load_scenario

    sc = load_scenario(ASSETS / "irregular_lesion.json")
    lesion = sc.lesion_surface()
    robot = RobotModel(load_default())
    r, n = np.asarray(sc.entry.point_m), np.asarray(sc.entry.axis)
    h = 0.0015
    lo, hi = lesion.lo_m, lesion.hi_m
    grid = np.mgrid[lo[0] : hi[0] : h, lo[1] : hi[1] : h, lo[2] : hi[2] : h].reshape(3, -1).T
    voxels = grid[lesion.contains(grid)]
    share = {}
    for on_snake in (0.0, 0.01, 0.02):
        ws = ToolWorkspace(robot.snake, robot.tool, r, n, math.radians(45), rcm_on_snake_m=on_snake)
        share[on_snake] = float(np.mean([ws.why_unreachable(p) is None for p in voxels]))
    assert 0.88 < share[0.0] < 0.94
    assert share[0.01] > 0.999
    assert share[0.02] == 1.0


def test_settings_and_entry_checks() -> None:
    with pytest.raises(ValueError, match="rcm_on_snake_m"):
        ControllerSettings(rcm_on_snake_m=0.03)
    with pytest.raises(ScenarioError, match="more than controller.rcm_on_snake_m"):
        parse_scenario(_scenario(_loop(), -0.015, 0.01, True))
