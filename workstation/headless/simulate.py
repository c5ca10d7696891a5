"""Headless closed-loop simulation of a scenario, with the physical snake as the robot.

Per control period ``k`` (``t_k = k / rate_hz``):

1. the reference ``p_ref(t_k)`` moves at the scenario's tip speed: first along the straight
   ``approach`` from the docked tip to the path start, then along the path (``track``);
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
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from workstation.control.controller import Controller, ControllerSettings
from workstation.control.docking import dock
from workstation.control.trajectory import Polyline
from workstation.control.workspace import ToolWorkspace
from workstation.headless.scenario import Scenario, ScenarioError
from workstation.kinematics.coupled import CoupledRobot
from workstation.kinematics.snake import SnakeModel, load_default
from workstation.kinematics.snake_physics import SnakePlant

FloatArray = NDArray[np.float64]

COLUMNS = (
    "t_s",
    "q1",
    "q2",
    "q3",
    "q4",
    "q5",
    "q6",
    "q_sdm_m",
    "target_x_m",
    "target_y_m",
    "target_z_m",
    "tip_x_m",
    "tip_y_m",
    "tip_z_m",
    "model_tip_x_m",
    "model_tip_y_m",
    "model_tip_z_m",
    "tip_error_m",
    "rcm_dist_m",
    "shaft_s_m",
    "step_us",
    "solve_us",
    "status",
    "phase",
)


@dataclass(frozen=True)
class Summary:
    """Figures of a run; tracking figures over ``track`` frames only (SI units)."""

    scenario: str
    rate_hz: float
    speed_m_s: float
    frames: int
    track_frames: int
    duration_s: float
    tip_error_mean_m: float
    tip_error_std_m: float
    tip_error_p99_m: float
    tip_error_max_m: float
    tip_error_max_at_s: float
    tip_error_max_at_m: list[float]
    model_error_max_m: float
    rcm_dist_max_m: float
    eps_m: float
    cable_min_m: float
    cable_max_m: float
    step_us_median: float
    step_us_p99: float
    step_us_max: float
    held_frames: int
    statuses: dict[str, int]

    def table(self) -> str:
        mm = 1000.0
        rows = [
            ("scenario", self.scenario),
            (
                "frames (track)",
                f"{self.frames} ({self.track_frames}) at {self.rate_hz:g} Hz, {self.duration_s:.1f} s",
            ),
            ("tip speed", f"{self.speed_m_s * mm:.1f} mm/s"),
            (
                "tip error mean ± std",
                f"{self.tip_error_mean_m * mm:.4f} ± {self.tip_error_std_m * mm:.4f} mm",
            ),
            (
                "tip error p99 / max",
                f"{self.tip_error_p99_m * mm:.4f} / {self.tip_error_max_m * mm:.4f} mm",
            ),
            ("worst at", f"t = {self.tip_error_max_at_s:.2f} s"),
            ("model vs plant tip, max", f"{self.model_error_max_m * mm:.4f} mm"),
            (
                "RCM distance max (ε)",
                f"{self.rcm_dist_max_m * mm:.4f} mm ({self.eps_m * mm:.2f} mm)",
            ),
            ("cable range used", f"{self.cable_min_m * mm:.3f} .. {self.cable_max_m * mm:.3f} mm"),
            (
                "step median / p99 / max",
                f"{self.step_us_median:.0f} / {self.step_us_p99:.0f} / {self.step_us_max:.0f} µs",
            ),
            ("held frames", f"{self.held_frames} {self.statuses}"),
        ]
        w = max(len(k) for k, _ in rows)
        line = "-" * (w + 3 + max(len(v) for _, v in rows))
        return "\n".join([line, *(f"{k:<{w}} | {v}" for k, v in rows), line])


class SimulationError(RuntimeError):
    """The scenario cannot be run (unreachable path points, docking failure)."""


def plant_tip_world(robot: CoupledRobot, plant: SnakePlant, q: FloatArray) -> FloatArray:
    """Tip of the physical snake at ``q``: ``T_world_snakebase · p_base_tip(plant)`` [m]."""
    T = robot.T_world_snakebase(q)
    return T[:3, :3] @ plant.tip(float(q[6])) + T[:3, 3]


def _path_index(track: Polyline, s_m: float, n_points: int) -> int:
    """Index of the path point at the start of the segment containing arc length ``s_m``."""
    return min(track.segment_index(s_m), n_points - 1)


def dry_run(
    robot: CoupledRobot,
    r: FloatArray,
    n: FloatArray,
    settings: ControllerSettings,
    q0: FloatArray,
    n_frames: int,
    reference: Callable[[int], tuple[FloatArray, str, float]],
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
        ref, _, _ = reference(k)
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
    robot = CoupledRobot(snake or load_default())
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

    tip0 = plant_tip_world(robot, plant, q)
    approach = Polyline.through(np.vstack([tip0, path[0]]))
    track = Polyline.through(path, closed=scenario.closed)
    t_approach = approach.length_m / v
    t_total = t_approach + track.length_m / v
    n_frames = int(math.ceil(t_total / dt - 1e-9)) + 1

    def reference(k: int) -> tuple[FloatArray, str, float]:
        t = k * dt
        if t < t_approach:
            return approach.at(v * t), "approach", -1.0
        s = v * (t - t_approach)
        return track.at(s), "track", s

    if not allow_lag:
        lagging = dry_run(robot, r, n, settings, q, n_frames, reference, dt, lag_limit_m)
        if lagging is not None:
            k, lag, binding = lagging
            ref, phase, s = reference(k)
            where = f"path_m[{_path_index(track, s, len(path))}]" if phase == "track" else "the approach"
            raise SimulationError(
                f"{where} near ({ref[0]:.4f}, {ref[1]:.4f}, {ref[2]:.4f}) m: the robot cannot follow there "
                f"(dry run on the model lags {lag * 1000:.2f} mm at t = {k * dt:.2f} s; binding: "
                f"{', '.join(binding) or 'none'}); no motion was started"
            )

    cols: dict[str, list[Any]] = {c: [] for c in COLUMNS}
    for k in range(n_frames):
        t = k * dt
        ref, phase, _ = reference(k)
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
        for c, val in zip(COLUMNS, row, strict=True):
            cols[c].append(val)

    data = {
        c: (np.asarray(v_) if c not in ("status", "phase") else np.asarray(v_, dtype=object)) for c, v_ in cols.items()
    }
    summary = summarize(scenario, settings.eps_m, data)
    if out_dir is not None:
        write_outputs(Path(out_dir), data, summary)
    return summary, data


def summarize(scenario: Scenario, eps_m: float, data: dict[str, np.ndarray]) -> Summary:
    track = data["phase"] == "track"
    if not np.any(track):
        raise SimulationError("the run has no track frames")
    err = data["tip_error_m"][track].astype(float)
    i_max = int(np.argmax(err))
    idx = np.flatnonzero(track)[i_max]
    model_err = np.linalg.norm(
        np.column_stack([data[f"tip_{a}_m"] - data[f"model_tip_{a}_m"] for a in "xyz"]).astype(float),
        axis=1,
    )
    step = data["step_us"].astype(float)
    statuses: dict[str, int] = {}
    for s in data["status"]:
        statuses[str(s)] = statuses.get(str(s), 0) + 1
    return Summary(
        scenario=scenario.name,
        rate_hz=scenario.rate_hz,
        speed_m_s=scenario.speed_m_s,
        frames=len(step),
        track_frames=int(track.sum()),
        duration_s=float(data["t_s"][-1]),
        tip_error_mean_m=float(err.mean()),
        tip_error_std_m=float(err.std()),
        tip_error_p99_m=float(np.percentile(err, 99)),
        tip_error_max_m=float(err.max()),
        tip_error_max_at_s=float(data["t_s"][idx]),
        tip_error_max_at_m=[float(data[f"tip_{a}_m"][idx]) for a in "xyz"],
        model_error_max_m=float(model_err.max()),
        rcm_dist_max_m=float(data["rcm_dist_m"].astype(float).max()),
        eps_m=eps_m,
        cable_min_m=float(data["q_sdm_m"].min()),
        cable_max_m=float(data["q_sdm_m"].max()),
        step_us_median=float(np.median(step)),
        step_us_p99=float(np.percentile(step, 99)),
        step_us_max=float(step.max()),
        held_frames=int(sum(n for s, n in statuses.items() if s != "solved")),
        statuses=statuses,
    )


def write_outputs(out: Path, data: dict[str, np.ndarray], summary: Summary) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / "frames.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        n = len(data["t_s"])
        for i in range(n):
            w.writerow([_fmt(data[c][i]) for c in COLUMNS])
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

    from workstation.control.docking import DockingError
    from workstation.headless.scenario import load_scenario

    try:
        sc = load_scenario(scenario_path)
        t0 = time.perf_counter()
        summary, data = run(sc, out, allow_lag=allow_lag)
        if record and out is not None:
            from workstation.recording.headless import record_simulation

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
