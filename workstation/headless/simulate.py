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
With a ``"world"`` (or a direction-dependent snake model) the loop is closed period by period
instead (``run_world``): the plant has the world's errors and the controller steps from what
it measures.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np

from workstation.control import (
    Controller,
    PathReference,
    PivotError,
    PivotFit,
    Polyline,
    TipCorrection,
    ToolWorkspace,
    build_fixtures,
    calibrated_tool,
    dock,
    fit_pivot_q,
    pivot_axes,
)
from workstation.core import (
    COVERAGE_COLUMN,
    DEFAULT_ANATOMY,
    FRAME_COLUMNS,
    WORLD_COLUMNS,
    CoverageGrid,
    FloatArray,
    TipSample,
    coverage_over,
)
from workstation.headless.scenario import Entry, Scenario, ScenarioError
from workstation.kinematics import (
    DirectionalSnakeModel,
    RobotModel,
    SnakeModel,
    SnakeModelError,
    SnakePlant,
    load_default,
    load_snake_model,
    tool_closest,
)
from workstation.kinematics.world import World, WorldPlant, WorldSpec
from workstation.recording import COVERAGE_NPZ, Summary, SummaryError, summarize

#: ``simulate --compare-feedback``: the run without the sensor's feedback, in this subfolder of ``--out``.
WITHOUT_FEEDBACK = "without_feedback"


class SimulationError(RuntimeError):
    """The scenario cannot be run (unreachable path points, docking failure)."""


def plant_tip_world(robot: RobotModel, plant: SnakePlant, q: FloatArray) -> FloatArray:
    """Tip of the physical snake at ``q``: ``T_world_snakebase · p_base_tip(plant)`` [m]."""
    T = robot.T_world_snakebase(q)
    return T[:3, :3] @ plant.tip(float(q[6])) + T[:3, 3]


def plant_rcm_distance(robot: RobotModel, plant: SnakePlant, q: FloatArray, r: FloatArray) -> float:
    """Distance of the RCM point ``r`` from the *physical* tool's centre line at ``q`` [m]: the shaft
    axis, or, when the point nearest ``r`` lies beyond the snake base, the plant's backbone
    (``SnakePlant.backbone``, the polyline through its notch joints)."""
    st = robot.evaluate(q)
    if float((r - st.p_shaft_start) @ st.axis) <= robot.tool.shaft_len_m:
        return robot.rcm_distance(q, r)
    pts = st.p_snakebase + plant.backbone(float(q[6]))[:, :3, 3] @ st.arm.R.T
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", r - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - r, axis=1)))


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
    farther than that from the target (from its nearest allowed point, with fixtures on, and not
    while a fixture binds), or where a step holds, and names the binding constraints:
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
            # With fixtures the tip follows the target's nearest allowed point, not the target.
            dx, dy, dz = (float(v) for v in res.tip_m - (ctrl.allowed_target(ref) if ctrl.fixtures else ref))
            lag = math.sqrt(dx * dx + dy * dy + dz * dz)
            # A fixture holding the tip back (its wall between the tip and the target) is no lag.
            if lag > lag_limit_m and not res.fixture:
                binding = ctrl.binding(res.q_next, ref, dt)
                return Plan(qs[:k], step_us[:k], solve_us[:k], status, (k, lag, binding))
        q = res.q_next
        qs[k] = q
        step_us[k] = res.step_us
        solve_us[k] = res.solve_us
        status.append(res.status.value)
    return Plan(qs, step_us, solve_us, status, None)


def _check_reach(robot: RobotModel, scenario: Scenario, cone_deg: float, rcm_on_snake_m: float = 0.0) -> None:
    """The path against the tool's reach through the entry (``ToolWorkspace``), before any motion."""
    entry = scenario.entry
    r = np.asarray(entry.point_m, dtype=float)
    n = np.asarray(entry.axis, dtype=float)
    ws = ToolWorkspace(robot.snake, robot.tool, r, n, math.radians(cone_deg), rcm_on_snake_m=rcm_on_snake_m)
    bad = ws.check_path(scenario.path_array())
    if bad:
        shown = "; ".join(str(b) for b in bad[:5])
        more = f" (+{len(bad) - 5} more)" if len(bad) > 5 else ""
        raise SimulationError(f"{len(bad)} path point(s) out of reach: {shown}{more}")


def _motion_columns(
    t_s: np.ndarray,
    qs: FloatArray,
    targets: FloatArray,
    tips: FloatArray,
    model: Any,
    robot: RobotModel,
    rcm_m: FloatArray,
) -> dict[str, np.ndarray]:
    """frames.csv's columns of the motion, in their order: time, joints, target, tip and model tip
    (world, [m]), tip error, RCM distance (``model``: ``RobotModel.evaluate_many`` of ``qs``), shaft s."""
    data: dict[str, np.ndarray] = {"t_s": t_s}
    for i in range(6):
        data[f"q{i + 1}"] = qs[:, i]
    data["q_sdm_m"] = qs[:, 6]
    for name, xyz in (("target", targets), ("tip", tips), ("model_tip", model.p_tip)):
        for j, a in enumerate("xyz"):
            data[f"{name}_{a}_m"] = xyz[:, j]
    data["tip_error_m"] = np.linalg.norm(tips - targets, axis=1)
    data["rcm_dist_m"] = model.rcm_dist
    # Bit for bit as the telemetry export recomputes it (closest_point), so an export equals frames.csv.
    data["shaft_s_m"] = np.array([robot.shaft_arc_m(q, rcm_m) for q in qs])
    return data


def _dry_run(
    ctrl: Controller, q0: FloatArray, reference: PathReference, path_len: int, dt: float, lag_limit_m: float | None
) -> tuple[FloatArray, list[str], FloatArray, Plan]:
    """The reference of every period and the controller's dry run over it on its model (``plan``);
    ``SimulationError`` names the first point it cannot follow."""
    n_frames = reference.end_period + 1
    targets, phases, arcs = reference.at_many(n_frames)
    steps = plan(ctrl, q0, targets, dt, lag_limit_m)
    if steps.lagging is not None:
        k, lag, binding = steps.lagging
        ref, phase, s = targets[k], phases[k], float(arcs[k])
        where = f"path_m[{_path_index(reference.line, s, path_len)}]" if phase == "track" else "the approach"
        raise SimulationError(
            f"{where} near ({ref[0]:.4f}, {ref[1]:.4f}, {ref[2]:.4f}) m: the robot cannot follow there "
            f"(dry run on the model lags {lag * 1000:.2f} mm at t = {k * dt:.2f} s; binding: "
            f"{', '.join(binding) or 'none'}); no motion was started"
        )
    return targets, phases, arcs, steps


def controller_snake(
    scenario: Scenario, snake: SnakeModel | DirectionalSnakeModel | None
) -> SnakeModel | DirectionalSnakeModel:
    """The controller's snake model: ``snake``, else the scenario's ``snake_model`` file, else the shipped one."""
    if snake is not None:
        return snake
    path = scenario.snake_model_path()
    if path is not None:
        try:
            return load_snake_model(path)
        except SnakeModelError as exc:
            raise SimulationError(f"snake_model: {exc}") from None
    return load_default()


def run(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    snake: SnakeModel | DirectionalSnakeModel | None = None,
    plant: SnakePlant | None = None,
    allow_lag: bool = False,
    lag_limit_m: float = 0.5e-3,
    world: WorldSpec | None = None,
    feedback: bool = True,
) -> tuple[Summary, dict[str, np.ndarray]]:
    """Dock, approach and track the scenario's path; optionally write ``frames.csv`` and ``summary.json``.

    Before any motion, the path is checked geometrically (``ToolWorkspace``) and then in a dry run
    of the controller on its own model (``plan``); a point the robot cannot follow within
    ``lag_limit_m`` raises ``SimulationError`` naming it, unless ``allow_lag``.
    ``world`` (default: the scenario's ``"world"``) or a direction-dependent ``snake`` runs the
    closed loop against a world (``run_world``); ``feedback=False`` ignores its tip sensor.
    Returns the summary and the recorded columns (numeric ones as arrays).
    """
    ctrl_snake = controller_snake(scenario, snake)
    spec = world if world is not None else scenario.world_spec()
    if spec is not None or isinstance(ctrl_snake, DirectionalSnakeModel):
        return run_world(
            scenario, spec or WorldSpec(name="none"), ctrl_snake, out_dir, allow_lag, lag_limit_m, feedback
        )
    settings = scenario.controller_settings()
    robot = RobotModel(ctrl_snake)
    plant = plant or SnakePlant()
    entry = scenario.entry
    r = np.asarray(entry.point_m, dtype=float)
    n = np.asarray(entry.axis, dtype=float)
    path = scenario.path_array()
    _check_reach(robot, scenario, settings.entry_cone_deg, settings.rcm_on_snake_m)

    q0 = dock(robot, r, n, entry.insertion_m, rcm_on_snake_m=settings.rcm_on_snake_m).q
    lesion = scenario.lesion_surface()
    ctrl = Controller(robot, r, n, settings, fixtures=build_fixtures(scenario.fixture_spec(), robot, lesion, r, n))
    dt = 1.0 / scenario.rate_hz
    v = scenario.speed_m_s

    track = Polyline.through(path, closed=scenario.closed)
    reference = PathReference(plant_tip_world(robot, plant, q0), track, v, dt)
    n_frames = reference.end_period + 1
    targets, phases, _, steps = _dry_run(ctrl, q0, reference, len(path), dt, None if allow_lag else lag_limit_m)

    # The motion: the simulated arm reaches each command; the plant's tip there, every frame at once.
    qs = steps.q
    model = robot.evaluate_many(qs, r)
    tip = np.einsum("nij,nj->ni", model.R, plant.tips(qs[:, 6])) + model.p_snakebase
    data = _motion_columns(np.arange(n_frames) * dt, qs, targets, tip, model, robot, r)
    if settings.rcm_on_snake_m > 0.0:  # the RCM may sit on the flexible part: measured on the plant
        data["rcm_dist_m"] = np.array([plant_rcm_distance(robot, plant, q, r) for q in qs])
        data["shaft_s_m"] = np.array([tool_closest(robot, robot.evaluate(q), r).closest.s for q in qs])
    data["tip_outside_lesion_m"] = lesion.signed_distance(tip)
    data["step_us"] = steps.step_us
    data["solve_us"] = steps.solve_us
    data["status"] = np.asarray(steps.status, dtype=object)
    data["phase"] = np.asarray(phases, dtype=object)
    data = {c: data[c] for c in FRAME_COLUMNS}
    data[COVERAGE_COLUMN], grid = coverage_over(lesion, tip)  # appended after the columns above
    try:
        summary = summarize(scenario, settings.eps_m, data)
    except SummaryError as exc:
        raise SimulationError(str(exc)) from None
    if out_dir is not None:
        write_outputs(Path(out_dir), data, summary, grid)
    return summary, data


def hole_clearance_m(robot: RobotModel) -> float:
    """The shaft's radial clearance in the hole [m] (8 mm hole, 6 mm shaft: 1 mm)."""
    return 0.5 * (DEFAULT_ANATOMY.hole_diameter_m - robot.tool.outer_diameter_m)


class ControllerSide(NamedTuple):
    """What runs on the controller's side of a world run: built from measurements only."""

    controller: Controller
    correction: TipCorrection
    targets: FloatArray  # the reference of every period, in the controller's (registered) frame [m]
    phases: list[str]
    rcm_m: FloatArray  # the RCM point registered at docking [m]
    pivot: PivotFit | None  # the pivot calibration at docking (None: none)


def controller_side(
    robot: RobotModel,
    scenario: Scenario,
    q_docked: FloatArray,
    directional: DirectionalSnakeModel | None,
    sensor_frame: str | None,
    allow_lag: bool = False,
    lag_limit_m: float = 0.5e-3,
    pivot_q: FloatArray | None = None,
) -> ControllerSide:
    """The controller, its tip correction and its reference after docking by hand at the measured
    ``q_docked``: the hole is registered where the model puts the shaft there (``insertion_m``
    inside it); the reference starts at the model tip (at rest the correction is 0).

    ``pivot_q``: the measured joints of the poses the shaft was pivoted through in the hole (shape
    (N, 7)): the hole is then the fitted pivot point and the tool model is moved so that its shaft
    passes through it (``control.pivot_calibration``)."""
    entry = scenario.entry
    dt = 1.0 / scenario.rate_hz
    fit = None
    if pivot_q is not None:
        try:
            fit = fit_pivot_q(pivot_q)
        except PivotError as exc:
            raise SimulationError(f"pivot calibration: {exc}") from None
        depth = robot.tool.flange_to_snakebase_m - entry.insertion_m
        robot = RobotModel(robot.snake, calibrated_tool(robot.tool, fit, depth))
    st = robot.state(q_docked)
    rcm = st.p_snakebase - entry.insertion_m * st.axis if fit is None else np.array(fit.p_world_m)
    fixtures = build_fixtures(scenario.fixture_spec(), robot, scenario.lesion_surface(), rcm, st.axis)
    ctrl = Controller(robot, rcm, st.axis, scenario.controller_settings(), fixtures=fixtures)
    track = Polyline.through(scenario.path_array(), closed=scenario.closed)
    reference = PathReference(st.p_tip, track, scenario.speed_m_s, dt)
    lag = None if allow_lag else lag_limit_m
    targets, phases, _, _ = _dry_run(ctrl, q_docked, reference, len(scenario.path_m), dt, lag)
    correction = TipCorrection(robot, q_docked, 0.0, directional, sensor_frame, scenario.feedback_settings())
    return ControllerSide(ctrl, correction, targets, phases, rcm, fit)


class PlantIO(Protocol):
    """The plant as the controller side reaches it: read the measurements, send a command."""

    def read(self, k: int, t_s: float) -> tuple[FloatArray, Sequence[TipSample]]:
        """The measured ``q`` (shape (7,)) and the tip samples delivered at period ``k`` (time ``t_s``)."""
        ...

    def command(self, k: int, t_s: float, q: FloatArray, dt: float) -> None:
        """Command ``q`` at period ``k``; the plant runs until ``t_s + dt``."""
        ...


class LoopRecord(NamedTuple):
    """What the controller side did every period of a closed-loop run."""

    q_cmd: FloatArray  # shape (N, 7)
    step_us: FloatArray
    solve_us: FloatArray
    status: list[str]
    feedback: list[str]


def close_loop(side: ControllerSide, io: PlantIO, dt: float) -> LoopRecord:
    """Per period ``k``: read ``q`` and the samples → ``TipCorrection`` → ``Controller.step`` toward
    ``p_ref − δ`` → command (a held step commands the last configuration again)."""
    n = len(side.targets)
    qs = np.empty((n, 7))
    step_us = np.empty(n)
    solve_us = np.empty(n)
    status: list[str] = []
    feedback: list[str] = []
    q_cmd: FloatArray | None = None
    for k in range(n):
        t = k * dt
        q_meas, samples = io.read(k, t)
        offset = side.correction.update(t, q_meas, samples if side.correction.frame is not None else ())
        res = side.controller.step(q_meas, side.targets[k] - offset, dt)
        if res.ok or q_cmd is None:
            q_cmd = np.array(res.q_next)
        io.command(k, t, q_cmd, dt)
        qs[k] = q_cmd
        step_us[k] = res.step_us
        solve_us[k] = res.solve_us
        status.append(res.status.value)
        feedback.append(side.correction.state)
    return LoopRecord(qs, step_us, solve_us, status, feedback)


class _WorldIO:
    """The plant side of a world run: the world's plant behind ``PlantIO``, and the truth per period
    (the true tip at the end of the period, the true shaft's distance from the true hole, the sample)."""

    def __init__(self, world: World, plant: WorldPlant, hole_m: FloatArray, n: int) -> None:
        self.world, self.plant, self.hole_m = world, plant, hole_m
        self.tips = np.empty((n, 3))
        self.true_rcm = np.empty(n)
        self.sensed = np.full((n, 3), np.nan)

    def read(self, k: int, t_s: float) -> tuple[FloatArray, Sequence[TipSample]]:
        q = self.plant.measured_q(t_s)
        samples = self.plant.samples(t_s)
        if samples:
            self.sensed[k] = samples[-1].p_m
        return q, samples

    def command(self, k: int, t_s: float, q: FloatArray, dt: float) -> None:
        self.plant.command_arm(q[:6], t_s)
        self.plant.command_cable(float(q[6]))
        self.plant.advance(t_s + dt)
        self.tips[k] = self.plant.tip()
        self.true_rcm[k] = self.world.hole_distance(self.plant.q_true, self.hole_m)


def _pivot_by_hand(
    robot: RobotModel,
    world: World,
    plant: WorldPlant,
    hole: FloatArray,
    axis: FloatArray,
    q_docked: FloatArray,
    entry: Entry,
) -> FloatArray:
    """The plant side of the pivot calibration: the surgeon pivots the *true* shaft in the *true* hole
    (freedrive) through ``entry.pivot_poses`` tilts of ``entry.pivot_tilt_deg`` around the hole's axis
    (where the arm cannot reach that tilt, two thirds or one third of it; where none, that pose is
    left out), then back to ``q_docked``; what the controller gets is the encoders' reading at each
    pose and at the docked one. Shape (poses held + 1, 7); the fit refuses too few or one-axis sets."""
    qs = [plant.measured_q(0.0)]
    for k in range(entry.pivot_poses):
        for tilt in (entry.pivot_tilt_deg, entry.pivot_tilt_deg * 2 / 3, entry.pivot_tilt_deg / 3):
            a = pivot_axes(axis, tilt, entry.pivot_poses)[k]
            try:
                q = world.dock(dock(robot, hole, a, entry.insertion_m).q, hole, a, entry.insertion_m)
            except ValueError:  # DockingError is one: the arm cannot hold this tilt
                continue
            plant.place(q)
            qs.append(plant.measured_q(0.0))
            break
    plant.place(q_docked)
    return np.array(qs)


def run_world(
    scenario: Scenario,
    spec: WorldSpec,
    snake: SnakeModel | DirectionalSnakeModel,
    out_dir: str | Path | None = None,
    allow_lag: bool = False,
    lag_limit_m: float = 0.5e-3,
    feedback: bool = True,
) -> tuple[Summary, dict[str, np.ndarray]]:
    """The scenario in a world, the loop closed every period (``docs/world.md``).

    Docking registers the hole: the *true* shaft is put through the *true* hole (as the surgeon
    guides it in freedrive) and the controller takes its RCM point and axis from its own model at
    the measured docked pose. Then per period ``k``: the plant's measured ``q`` and delivered tip
    samples → ``TipCorrection`` (the model's and the sensor's correction ``δ``) → ``Controller.step``
    toward ``p_ref − δ`` → the command to the plant, which lags it for one period. The rows hold the
    *true* tip and the *true* target (the registered path point, displaced by the registration
    error) in the world frame, the model's tip and RCM distance at the command, and ``WORLD_COLUMNS``.
    The controller side never sees ``spec``: only the plant does.
    """
    settings = scenario.controller_settings()
    directional = snake if isinstance(snake, DirectionalSnakeModel) else None
    robot = RobotModel(snake.curve if isinstance(snake, DirectionalSnakeModel) else snake)
    _check_reach(robot, scenario, settings.entry_cone_deg)
    entry = scenario.entry
    dt = 1.0 / scenario.rate_hz

    # The plant side: the world, docked by hand (the nominal IK at the true hole starts the search).
    world = World(spec, scenario.cup_center_m(), robot.tool)
    hole = world.true_point(np.asarray(entry.point_m))
    hole_axis = world.true_axis(np.asarray(entry.axis))
    q_hand = dock(robot, hole, hole_axis, entry.insertion_m).q
    try:
        q_docked = world.dock(q_hand, hole, hole_axis, entry.insertion_m)
    except ValueError as exc:
        raise SimulationError(f"docking in the world: {exc}") from None
    plant = WorldPlant(world, q_docked)
    pivot_q = _pivot_by_hand(robot, world, plant, hole, hole_axis, q_docked, entry) if entry.pivot_poses else None
    sensor_frame = plant.sensor.frame if plant.sensor is not None and feedback else None
    q_meas = plant.measured_q(0.0)

    # The controller side sees only what is measured (``q_meas``, the samples), never ``world``.
    side = controller_side(robot, scenario, q_meas, directional, sensor_frame, allow_lag, lag_limit_m, pivot_q)
    io = _WorldIO(world, plant, hole, len(side.targets))
    loop = close_loop(side, io, dt)
    qs, targets, phases, rcm = loop.q_cmd, side.targets, side.phases, side.rcm_m
    tips, sensed, true_rcm = io.tips, io.sensed, io.true_rcm

    model = side.controller.model.evaluate_many(qs, rcm)
    true_targets = world.true_points(targets)
    data = _motion_columns(np.arange(len(qs)) * dt, qs, true_targets, tips, model, side.controller.model, rcm)
    lesion, in_anatomy = scenario.lesion_surface(), world.anatomy_points(tips)
    data["tip_outside_lesion_m"] = lesion.signed_distance(in_anatomy)
    data["step_us"] = loop.step_us
    data["solve_us"] = loop.solve_us
    data["status"] = np.asarray(loop.status, dtype=object)
    data["phase"] = np.asarray(phases, dtype=object)
    clearance = hole_clearance_m(robot)
    data["true_rcm_dist_m"] = true_rcm
    for j, a in enumerate("xyz"):
        data[f"sensor_tip_{a}_m"] = sensed[:, j]
    data["wall_contact"] = (true_rcm > clearance).astype(np.int64)
    data["feedback"] = np.asarray(loop.feedback, dtype=object)
    data[COVERAGE_COLUMN], grid = coverage_over(lesion, in_anatomy)
    try:
        summary = summarize(scenario, settings.eps_m, data)
    except SummaryError as exc:
        raise SimulationError(str(exc)) from None
    c = side.correction.counts
    states = {s: loop.feedback.count(s) for s in dict.fromkeys(loop.feedback)}
    summary = summary.with_world(
        world=spec.to_dict(),
        hole_clearance_m=clearance,
        feedback={
            "sensor": spec.sensor.kind if sensor_frame is not None else "none",
            "snake_model": "direction-dependent" if directional is not None else "one-curve",
            "states": states,
            "samples_received": c.received,
            "samples_accepted": c.accepted,
            "samples_rejected": c.rejected,
            "samples_too_old": c.too_old,
            "reacquired": c.reacquired,
        },
        data=data,
        pivot=side.pivot.to_dict() if side.pivot is not None else None,
    )
    if out_dir is not None:
        write_outputs(Path(out_dir), data, summary, grid)
    return summary, data


def write_outputs(
    out: Path, data: dict[str, np.ndarray], summary: Summary, coverage: CoverageGrid | None = None
) -> None:
    """``frames.csv`` (floats as ``repr``, text as is; a column at a time; ``FRAME_COLUMNS``, then
    ``WORLD_COLUMNS`` in a world run, then ``coverage``) and ``summary.json`` (a world run's figures only
    when it is one) in ``out``; with ``coverage`` its grid at the end in ``coverage.npz`` (``save_coverage``)."""
    out.mkdir(parents=True, exist_ok=True)
    names = [*FRAME_COLUMNS, *(c for c in WORLD_COLUMNS if c in data), *(c for c in (COVERAGE_COLUMN,) if c in data)]
    cols = [list(map(_fmt, data[c].tolist())) for c in names]
    lines = [",".join(names), *map(",".join, zip(*cols, strict=True))]
    (out / "frames.csv").write_text("\n".join(lines) + "\n", newline="\r\n")
    (out / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
    if coverage is not None:
        save_coverage(out / COVERAGE_NPZ, coverage)


def save_coverage(path: Path, grid: CoverageGrid) -> None:
    """The grid (``origin_m``, ``voxel_m``, ``radius_m``) and its ``inside`` and ``covered`` masks, as ``.npz``
    (``COVERAGE_NPZ`` beside ``frames.csv``: ``report`` draws what is left)."""
    np.savez_compressed(
        path,
        origin_m=grid.origin_m,
        voxel_m=grid.voxel_m,
        radius_m=grid.radius_m,
        inside=grid.inside,
        covered=grid.covered,
    )


def _fmt(v: Any) -> str:
    if type(v) is float:
        return repr(v)
    if isinstance(v, str):
        return v
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def main_simulate(
    scenario_path: str,
    out: str | None,
    allow_lag: bool = False,
    record: bool = False,
    snake_model: str | None = None,
    compare_feedback: bool = False,
) -> int:
    """CLI entry: run, print the table; errors as one line, exit code 2. ``record``: also write
    ``telemetry.mcap`` and ``scene.viser`` into ``out`` (``workstation.recording.headless``).
    ``snake_model``: the controller's model file; ``compare_feedback``: in a world with a tip sensor,
    also run without its feedback into ``out/without_feedback`` (the report draws both)."""
    import sys

    from workstation.control import DockingError
    from workstation.control.controller import load_kernel
    from workstation.headless.scenario import load_scenario

    try:
        sc = load_scenario(scenario_path)
        snake = None
        if snake_model is not None:
            try:
                snake = load_snake_model(snake_model)
            except SnakeModelError as exc:
                raise SimulationError(f"--snake-model: {exc}") from None
        spec = sc.world_spec()
        if compare_feedback and (spec is None or spec.sensor.kind == "none"):
            raise SimulationError("--compare-feedback: the scenario's world has no tip sensor to compare with")
        if record and (spec is not None or isinstance(snake, DirectionalSnakeModel)):
            raise SimulationError(
                "--record: a run in a world is not recorded yet (its telemetry would miss the world's columns "
                "and the registered RCM); frames.csv and summary.json hold it"
            )
        # Start-up, before the run's clock: the compiled control step (numba and its cached kernel).
        t_kernel = time.perf_counter()
        load_kernel()
        t0 = time.perf_counter()
        summary, data = run(sc, out, snake=snake, allow_lag=allow_lag)
        t_run = time.perf_counter() - t0
        other = None
        if compare_feedback and out is not None:
            other, _ = run(sc, Path(out) / WITHOUT_FEEDBACK, snake=snake, allow_lag=allow_lag, feedback=False)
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
    if other is not None:
        print(
            f"without the sensor's feedback: tip error mean {other.tip_error_mean_m * 1e3:.4f} mm, "
            f"max {other.tip_error_max_m * 1e3:.4f} mm, wall contact frames {other.wall_contact_frames} "
            f"({out}/{WITHOUT_FEEDBACK})"
        )
    print(
        f"compiled control step loaded in {t0 - t_kernel:.2f} s; simulated in {t_run:.2f} s"
        + (f"; wrote {out}/frames.csv and summary.json" if out else "")
    )
    return 0
