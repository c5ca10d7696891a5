"""Headless closed-loop simulation of a scenario, with the physical snake as the robot.

Per control period ``k`` (``t_k = k / rate_hz``):

1. the reference ``p_ref(t_k)`` moves at the scenario's tip speed: first along the straight
   ``approach`` from the docked tip to the path start, then along the path (``track``;
   ``control.reference.PathReference``, as the live loop's paths);
2. ``Controller.step`` (which knows only the fitted snake model) computes ``q_{k+1}``;
3. the simulated arm reaches it exactly; the tip is the *plant's* tip at ``q_{k+1}``
   (``snake_physics``), placed by the UR5 DH model;
4. a row of ``frames.csv`` is written: the tip error of that period is ``|tip − p_ref(t_k)|``.

The controller sees only ``q`` and the reference, and the simulated arm reaches every command
exactly, so the pre-motion dry run on the model (``plan``) already is the sequence of commands:
the run applies it to the plant (all frames at once) instead of stepping a second time.
``summary.json`` holds the figures of the ``track`` frames (SI), printed as a table in mm.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from workstation.control import Controller, PathReference, Polyline, ToolWorkspace, dock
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


class Plan(NamedTuple):
    """The controller's run over the reference on its own model (``plan``), one row per period.

    Attributes:
        q: the commanded configuration after each period. Shape (N, 7).
        step_us, solve_us: timings of each step [µs]. Shape (N,).
        status: each step's status (``QpStatus`` values).
        lagging: ``(frame, lag [m], binding constraints)`` at the first frame whose model tip is more
            than the lag limit from the reference (the plan stops there), or None.
    """

    q: FloatArray
    step_us: FloatArray
    solve_us: FloatArray
    status: list[str]
    lagging: tuple[int, float, list[str]] | None


def plan(ctrl: Controller, q0: FloatArray, targets: FloatArray, dt: float, lag_limit_m: float | None) -> Plan:
    """Step ``ctrl`` from ``q0`` toward each row of ``targets`` (shape (N, 3)) on the model.

    With a ``lag_limit_m``, stops at the first frame where the model tip (the step's own check) is
    farther than that from the target, or where a step holds, and names the binding constraints:
    the dry run that catches what the geometric check cannot (the UR5's reach, joint limits and
    speeds) before any motion.
    """
    n = len(targets)
    qs = np.empty((n, 7))
    step_us = np.empty(n)
    solve_us = np.empty(n)
    status: list[str] = []
    q = np.asarray(q0, dtype=float).copy()
    for k in range(n):
        ref = targets[k]
        res = ctrl.step(q, ref, dt)
        if lag_limit_m is not None:
            if not res.ok:
                return Plan(qs[:k], step_us[:k], solve_us[:k], status, (k, float("inf"), [f"solver: {res.message}"]))
            assert res.tip_m is not None
            dx, dy, dz = (float(v) for v in res.tip_m - ref)
            lag = math.sqrt(dx * dx + dy * dy + dz * dz)
            if lag > lag_limit_m:
                binding = ctrl.binding(res.q_next, ref, dt)
                return Plan(qs[:k], step_us[:k], solve_us[:k], status, (k, lag, binding))
        q = res.q_next
        qs[k] = q
        step_us[k] = res.step_us
        solve_us[k] = res.solve_us
        status.append(res.status.value)
    return Plan(qs, step_us, solve_us, status, None)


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
    of the controller on its own model (``plan``); a point the robot cannot follow within
    ``lag_limit_m`` raises ``SimulationError`` naming it, unless ``allow_lag``.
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

    q0 = dock(robot, r, n, entry.insertion_m).q
    ctrl = Controller(robot, r, n, settings)
    dt = 1.0 / scenario.rate_hz
    v = scenario.speed_m_s

    track = Polyline.through(path, closed=scenario.closed)
    reference = PathReference(plant_tip_world(robot, plant, q0), track, v, dt)
    n_frames = reference.end_period + 1
    targets, phases, arcs = reference.at_many(n_frames)

    steps = plan(ctrl, q0, targets, dt, None if allow_lag else lag_limit_m)
    if steps.lagging is not None:
        k, lag, binding = steps.lagging
        ref, phase, s = targets[k], phases[k], float(arcs[k])
        where = f"path_m[{_path_index(track, s, len(path))}]" if phase == "track" else "the approach"
        raise SimulationError(
            f"{where} near ({ref[0]:.4f}, {ref[1]:.4f}, {ref[2]:.4f}) m: the robot cannot follow there "
            f"(dry run on the model lags {lag * 1000:.2f} mm at t = {k * dt:.2f} s; binding: "
            f"{', '.join(binding) or 'none'}); no motion was started"
        )

    # The motion: the simulated arm reaches each command; the plant's tip there, every frame at once.
    qs = steps.q
    model = robot.evaluate_many(qs, r)
    tip = np.einsum("nij,nj->ni", model.R, plant.tips(qs[:, 6])) + model.p_snakebase
    data: dict[str, np.ndarray] = {"t_s": np.arange(n_frames) * dt}
    for i in range(6):
        data[f"q{i + 1}"] = qs[:, i]
    data["q_sdm_m"] = qs[:, 6]
    for j, a in enumerate("xyz"):
        data[f"target_{a}_m"] = targets[:, j]
    for j, a in enumerate("xyz"):
        data[f"tip_{a}_m"] = tip[:, j]
    for j, a in enumerate("xyz"):
        data[f"model_tip_{a}_m"] = model.p_tip[:, j]
    data["tip_error_m"] = np.linalg.norm(tip - targets, axis=1)
    data["rcm_dist_m"] = model.rcm_dist
    # Bit for bit as the telemetry export recomputes it (closest_point), so an export equals frames.csv.
    data["shaft_s_m"] = np.array([robot.shaft_arc_m(q, r) for q in qs])
    data["step_us"] = steps.step_us
    data["solve_us"] = steps.solve_us
    data["status"] = np.asarray(steps.status, dtype=object)
    data["phase"] = np.asarray(phases, dtype=object)
    data = {c: data[c] for c in FRAME_COLUMNS}
    try:
        summary = summarize(scenario, settings.eps_m, data)
    except SummaryError as exc:
        raise SimulationError(str(exc)) from None
    if out_dir is not None:
        write_outputs(Path(out_dir), data, summary)
    return summary, data


def write_outputs(out: Path, data: dict[str, np.ndarray], summary: Summary) -> None:
    """``frames.csv`` (floats as ``repr``, text as is; a column at a time) and ``summary.json`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    cols = [list(map(_fmt, data[c].tolist())) for c in FRAME_COLUMNS]
    lines = [",".join(FRAME_COLUMNS), *map(",".join, zip(*cols, strict=True))]
    (out / "frames.csv").write_text("\n".join(lines) + "\n", newline="\r\n")
    (out / "summary.json").write_text(json.dumps(asdict(summary), indent=2) + "\n")


def _fmt(v: Any) -> str:
    if type(v) is float:
        return repr(v)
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
    from workstation.control.controller import load_kernel
    from workstation.headless.scenario import load_scenario

    try:
        sc = load_scenario(scenario_path)
        # Start-up, before the run's clock: the compiled control step (numba and its cached kernel).
        t_kernel = time.perf_counter()
        load_kernel()
        t0 = time.perf_counter()
        summary, data = run(sc, out, allow_lag=allow_lag)
        t_run = time.perf_counter() - t0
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
        f"compiled control step loaded in {t0 - t_kernel:.2f} s; simulated in {t_run:.2f} s"
        + (f"; wrote {out}/frames.csv and summary.json" if out else "")
    )
    return 0
