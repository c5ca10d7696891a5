"""Headless closed-loop simulation of a scenario, with the physical snake as the robot.

Per control period ``k`` (``t_k = k / rate_hz``):

1. the reference ``p_ref(t_k)`` moves at the scenario's tip speed: first along the straight
   ``approach`` from the docked tip to the path start, then along the path (``track``;
   ``control.reference.PathReference``, as the live loop's paths);
2. ``Controller.step`` (which knows only the fitted snake model) computes ``q_{k+1}``;
3. the simulated arm reaches it exactly; the tip is the *plant's* tip at ``q_{k+1}``
   (``snake_physics``), placed by the UR5 DH model;
4. a row of ``frames.csv`` is written: the tip error of that period is ``|tip − p_ref(t_k)|``.

``summary.json`` holds the figures of the ``track`` frames (SI), printed as a table in mm.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from workstation.control import Controller, ControllerSettings, PathReference, Polyline, ToolWorkspace, dock
from workstation.core import FRAME_COLUMNS, FloatArray
from workstation.headless.scenario import Scenario, ScenarioError
from workstation.kinematics import RobotModel, SnakeModel, SnakePlant, load_default
from workstation.recording import Summary, SummaryError, summarize


class SimulationError(RuntimeError):
    """The scenario cannot be run (unreachable path points, docking failure)."""


def plant_tip_world(robot: RobotModel, plant: SnakePlant, q: FloatArray) -> FloatArray:
    """Tip of the physical snake at ``q``: ``T_world_snakebase · p_base_tip(plant)`` [m]."""
    T = robot.T_world_snakebase(q)
    return T[:3, :3] @ plant.tip(float(q[6])) + T[:3, 3]


def _path_index(track: Polyline, s_m: float, n_points: int) -> int:
    """Index of the path point at the start of the segment containing arc length ``s_m``."""
    return min(track.segment_index(s_m), n_points - 1)


def dry_run(
    robot: RobotModel,
    r: FloatArray,
    n: FloatArray,
    settings: ControllerSettings,
    q0: FloatArray,
    n_frames: int,
    reference: PathReference,
    dt: float,
    lag_limit_m: float,
) -> tuple[int, float, list[str]] | None:
    """Run the whole reference on the *model* before any motion (the controller's own prediction).

    Returns ``(frame, lag [m], binding constraints)`` at the first frame where the model tip is
    more than ``lag_limit_m`` from the reference, or None if the model follows everywhere.
    Catches what the geometric check cannot: the UR5's own reach, joint limits and speeds.
    """
    ctrl = Controller(robot, r, n, settings)
    q = q0.copy()
    for k in range(n_frames):
        ref = reference.at(k).point_m
        res = ctrl.step(q, ref, dt)
        if not res.ok:
            return k, float("inf"), [f"solver: {res.message}"]
        q = res.q_next
        lag = float(np.linalg.norm(robot.evaluate(q).p_tip - ref))
        if lag > lag_limit_m:
            return k, lag, ctrl.binding(q, ref, dt)
    return None


def run(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    snake: SnakeModel | None = None,
    plant: SnakePlant | None = None,
    allow_lag: bool = False,
    lag_limit_m: float = 0.5e-3,
) -> tuple[Summary, dict[str, np.ndarray]]:
    """Dock, approach and track the scenario's path; optionally write ``frames.csv`` and ``summary.json``.

    Before any motion, the path is checked geometrically (``ToolWorkspace``) and then in a dry run
    of the controller on its own model; a point the robot cannot follow within ``lag_limit_m``
    raises ``SimulationError`` naming it, unless ``allow_lag``.
    Returns the summary and the recorded columns (numeric ones as arrays).
    """
    settings = scenario.controller_settings()
    robot = RobotModel(snake or load_default())
    plant = plant or SnakePlant()
    entry = scenario.entry
    r = np.asarray(entry.point_m, dtype=float)
    n = np.asarray(entry.axis, dtype=float)
    path = scenario.path_array()

    ws = ToolWorkspace(robot.snake, robot.tool, r, n, math.radians(settings.entry_cone_deg))
    bad = ws.check_path(path)
    if bad:
        shown = "; ".join(str(b) for b in bad[:5])
        more = f" (+{len(bad) - 5} more)" if len(bad) > 5 else ""
        raise SimulationError(f"{len(bad)} path point(s) out of reach: {shown}{more}")

    q = dock(robot, r, n, entry.insertion_m).q
    ctrl = Controller(robot, r, n, settings)
    dt = 1.0 / scenario.rate_hz
    v = scenario.speed_m_s

    track = Polyline.through(path, closed=scenario.closed)
    reference = PathReference(plant_tip_world(robot, plant, q), track, v, dt)
    n_frames = reference.end_period + 1

    if not allow_lag:
        lagging = dry_run(robot, r, n, settings, q, n_frames, reference, dt, lag_limit_m)
        if lagging is not None:
            k, lag, binding = lagging
            ref, phase, s = reference.at(k)
            where = f"path_m[{_path_index(track, s, len(path))}]" if phase == "track" else "the approach"
            raise SimulationError(
                f"{where} near ({ref[0]:.4f}, {ref[1]:.4f}, {ref[2]:.4f}) m: the robot cannot follow there "
                f"(dry run on the model lags {lag * 1000:.2f} mm at t = {k * dt:.2f} s; binding: "
                f"{', '.join(binding) or 'none'}); no motion was started"
            )

    cols: dict[str, list[Any]] = {c: [] for c in FRAME_COLUMNS}
    for k in range(n_frames):
        t = k * dt
        ref, phase, _ = reference.at(k)
        res = ctrl.step(q, ref, dt)
        q = res.q_next
        tip = plant_tip_world(robot, plant, q)
        model = robot.evaluate(q)
        cp = robot.closest_point(model, r)
        row = (
            t,
            *q.tolist(),
            *ref.tolist(),
            *tip.tolist(),
            *model.p_tip.tolist(),
            float(np.linalg.norm(tip - ref)),
            cp.distance_m,
            cp.s,
            res.step_us,
            res.solve_us,
            res.status.value,
            phase,
        )
        for c, val in zip(FRAME_COLUMNS, row, strict=True):
            cols[c].append(val)

    data = {
        c: (np.asarray(v_) if c not in ("status", "phase") else np.asarray(v_, dtype=object)) for c, v_ in cols.items()
    }
    try:
        summary = summarize(scenario, settings.eps_m, data)
    except SummaryError as exc:
        raise SimulationError(str(exc)) from None
    if out_dir is not None:
        write_outputs(Path(out_dir), data, summary)
    return summary, data


def write_outputs(out: Path, data: dict[str, np.ndarray], summary: Summary) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / "frames.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FRAME_COLUMNS)
        n = len(data["t_s"])
        for i in range(n):
            w.writerow([_fmt(data[c][i]) for c in FRAME_COLUMNS])
    (out / "summary.json").write_text(json.dumps(asdict(summary), indent=2) + "\n")


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def main_simulate(scenario_path: str, out: str | None, allow_lag: bool = False, record: bool = False) -> int:
    """CLI entry: run, print the table; errors as one line, exit code 2. ``record``: also write
    ``telemetry.mcap`` and ``scene.viser`` into ``out`` (``workstation.recording.headless``)."""
    import sys

    from workstation.control import DockingError
    from workstation.headless.scenario import load_scenario

    try:
        sc = load_scenario(scenario_path)
        t0 = time.perf_counter()
        summary, data = run(sc, out, allow_lag=allow_lag)
        if record and out is not None:
            from workstation.headless.record import record_simulation

            rec = record_simulation(sc, data, out, progress=lambda m: print(m, flush=True))
            sizes = ", ".join(
                f"{Path(rec[k]).name} {rec[k + '_bytes'] / 1e6:.2f} MB" for k in ("mcap", "viser") if k in rec
            )
            print(f"recorded: {sizes}")
    except (ScenarioError, SimulationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except DockingError as exc:
        print(f"error: entry: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write the outputs to {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(summary.table())
    print(
        f"simulated in {time.perf_counter() - t0:.1f} s" + (f"; wrote {out}/frames.csv and summary.json" if out else "")
    )
    return 0
