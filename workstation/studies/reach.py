"""Reach planning: which lesion voxels the tip can hold through one screw hole at one insertion.

Per voxel center ``p`` (the lesion's voxel grid, ``lesion_voxels``), in order:

1. the geometric checks (``GEOMETRIC_CHECKS``): today the tool's workspace through the RCM
   (``control.ToolWorkspace``: reach, straight-shaft insertion range, entry cone); a fixture
   check (the tool's body inside the lesion ∪ the hole's channel) slots in as one more;
2. the dry run (``DryRun``): the controller, on its own model, from a docked configuration:
   the reference moves in a straight line to ``p`` at ``speed_m_s`` and stays there ``hold_s``;
   ``p`` is held if every step solves (RCM polygon, cable and joint limits, speeds, entry cone),
   the tip never lags its reference by more than ``lag_limit_m`` and it ends within
   ``tolerance_m`` of ``p``. Each run starts from the previous held voxel's configuration (the
   voxels are visited in a serpentine order, neighbours a voxel apart) and, if that fails, again
   from the docked one; a voxel is unreachable only if the run from the docked pose fails too.

A chunk of voxels is one task; its result depends only on the case and the chunk (never on the
worker), so any number of workers gives the same coverage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from workstation.control import Controller, ControllerSettings, ToolWorkspace, dock
from workstation.core import Anatomy, FloatArray
from workstation.kinematics import RobotModel, SnakeModel

#: The dry run's control rate [Hz] (the UR5 CB3's, as ``serve`` and the shipped scenario).
RATE_HZ = 125.0


def lesion_voxels(anatomy: Anatomy, voxel_m: float) -> FloatArray:
    """Centers of the voxels of edge ``voxel_m`` inside the lesion [m], world frame. Shape (N, 3).

    The grid is world-aligned with a node at the lesion's center; a voxel counts when its center
    is inside the ellipsoid. Order: serpentine (x slabs, y rows alternating, z alternating), so
    consecutive voxels are neighbours."""
    R, c = anatomy.lesion_frame()
    axes = np.asarray(anatomy.lesion_semi_axes_m)
    n = int(math.ceil(float(axes.max()) / voxel_m))
    g = np.arange(-n, n + 1) * voxel_m
    out = []
    row = 0
    for i, x in enumerate(g):
        ys = g if i % 2 == 0 else g[::-1]
        for y in ys:
            zs = g if row % 2 == 0 else g[::-1]
            row += 1
            pts = c + np.column_stack([np.full(len(zs), x), np.full(len(zs), y), zs])
            local = (pts - c) @ R
            out.append(pts[np.sum((local / axes) ** 2, axis=1) <= 1.0])
    return np.vstack(out)


@dataclass(frozen=True)
class ReachContext:
    """What every reach task needs, put once in Ray's object store by the driver.

    Attributes:
        snake: the controller's fitted snake model.
        settings: the controller's settings (the study's overrides applied).
        voxels_m: the lesion's voxel centers [m]. Shape (N, 3).
        speed_m_s, hold_s, tolerance_m, lag_limit_m: the dry run's parameters (module docstring).
    """

    snake: SnakeModel
    settings: ControllerSettings
    voxels_m: FloatArray
    speed_m_s: float
    hold_s: float
    tolerance_m: float
    lag_limit_m: float


@dataclass(frozen=True)
class Entry:
    """One case's entry: the hole's center (RCM point) [m], its unit axis into the body, the docking
    depth [m] and the docked configuration (Shape (7,))."""

    hole: str
    point_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    insertion_m: float
    q_docked: tuple[float, ...]


def dock_entry(snake: SnakeModel, hole: str, point_m: Any, axis: Any, insertion_m: float) -> Entry:
    """Dock (closed-form IK, about a millisecond); raises ``control.DockingError`` with the reason."""
    res = dock(RobotModel(snake), np.asarray(point_m, dtype=float), np.asarray(axis, dtype=float), insertion_m)
    p, a = (tuple(float(v) for v in x) for x in (point_m, axis))
    return Entry(hole, p, a, float(insertion_m), tuple(float(v) for v in res.q))  # type: ignore[arg-type]


class GeometricCheck(Protocol):
    """A per-voxel check that needs no motion: None if ``p`` passes, else why not."""

    name: str

    def why_not(self, p: FloatArray) -> str | None: ...


class WorkspaceCheck:
    """The tool's reach through the RCM (``control.ToolWorkspace``)."""

    name = "workspace"

    def __init__(self, robot: RobotModel, entry: Entry, settings: ControllerSettings) -> None:
        cone = math.radians(settings.entry_cone_deg)
        self.ws = ToolWorkspace(robot.snake, robot.tool, np.asarray(entry.point_m), np.asarray(entry.axis), cone)

    def why_not(self, p: FloatArray) -> str | None:
        return self.ws.why_unreachable(p)


#: The geometric checks, in order (each a class taking ``(robot, entry, settings)``).
GEOMETRIC_CHECKS: tuple[type[WorkspaceCheck], ...] = (WorkspaceCheck,)


class DryRun:
    """The controller held at voxels, on its own model (module docstring, step 2)."""

    name = "dry_run"

    def __init__(self, robot: RobotModel, entry: Entry, ctx: ReachContext) -> None:
        self.robot = robot
        self.ctx = ctx
        self.ctrl = Controller(robot, np.asarray(entry.point_m), np.asarray(entry.axis), ctx.settings)
        self.q_docked = np.asarray(entry.q_docked, dtype=float)
        self.q_last: FloatArray | None = None
        self.dt = 1.0 / RATE_HZ
        self.n_hold = int(math.ceil(ctx.hold_s / self.dt - 1e-9))
        self.steps = 0

    def hold(self, p: FloatArray) -> tuple[str | None, FloatArray | None]:
        """``(None, q held)`` if the tip can hold ``p`` [m], else ``(why, None)``."""
        why = ""
        for q0 in ([self.q_last] if self.q_last is not None else []) + [self.q_docked]:
            why_run, q_end = self._run(q0, p)
            if why_run is None:
                self.q_last = q_end
                return None, q_end
            why = why_run
        return why, None

    def _run(self, q0: FloatArray, p: FloatArray) -> tuple[str | None, FloatArray]:
        ctx, dt = self.ctx, self.dt
        tip0 = self.robot.tip_position(q0)
        dist = float(np.linalg.norm(p - tip0))
        n_move = int(math.ceil(dist / (ctx.speed_m_s * dt) - 1e-9))
        q = q0.copy()
        tip = tip0
        for k in range(1, n_move + self.n_hold + 1):
            ref = tip0 + (p - tip0) * min(1.0, k / n_move) if n_move > 0 else p
            res = self.ctrl.step(q, ref, dt)
            self.steps += 1
            if not res.ok:
                return f"the step holds at {k * dt:.2f} s: {res.message}", q
            assert res.tip_m is not None
            tip = res.tip_m
            lag = float(np.linalg.norm(tip - ref))
            if lag > ctx.lag_limit_m:
                binding = self.ctrl.binding(res.q_next, ref, dt)
                return f"lags {lag * 1000:.2f} mm at {k * dt:.2f} s (binding: {', '.join(binding) or 'none'})", q
            q = res.q_next
        miss = float(np.linalg.norm(tip - p))
        if miss > ctx.tolerance_m:
            return f"ends {miss * 1000:.3f} mm from the voxel", q
        return None, q


def check_chunk(ctx: ReachContext, entry: Entry, start: int, stop: int) -> dict[str, Any]:
    """Voxels ``start:stop`` of ``ctx.voxels_m`` through ``entry``: per voxel whether it is held,
    the check that refused it (``""`` when held), why, and the shaft's tilt from the hole axis
    where held [deg] (NaN otherwise); plus the controller steps taken."""
    robot = RobotModel(ctx.snake)
    checks = [cls(robot, entry, ctx.settings) for cls in GEOMETRIC_CHECKS]
    run = DryRun(robot, entry, ctx)
    axis = np.asarray(entry.axis)
    reachable: list[bool] = []
    refused_by: list[str] = []
    why: list[str] = []
    tilt: list[float] = []
    for p in ctx.voxels_m[start:stop]:
        verdict: tuple[str, str] | None = None
        for check in checks:
            reason = check.why_not(p)
            if reason is not None:
                verdict = (check.name, reason)
                break
        q_held = None
        if verdict is None:
            reason, q_held = run.hold(p)
            if reason is not None:
                verdict = (run.name, reason)
        if verdict is None:
            assert q_held is not None
            shaft = robot.T_world_snakebase(q_held)[:3, 2]
            c = float(np.clip(shaft @ axis, -1.0, 1.0))
            reachable.append(True)
            refused_by.append("")
            why.append("")
            tilt.append(math.degrees(math.acos(c)))
        else:
            reachable.append(False)
            refused_by.append(verdict[0])
            why.append(verdict[1])
            tilt.append(float("nan"))
    return {"reachable": reachable, "refused_by": refused_by, "why": why, "tilt_deg": tilt, "steps": run.steps}


def rank_cases(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The ok cases, best first: highest coverage, then the least mean shaft tilt (less lever on the
    hole's channel), then the study's order."""
    ok = [r for r in rows if r.get("status") == "ok"]

    def key(r: dict[str, Any]) -> tuple[float, float, int]:
        tilt = r["tilt_mean_deg"]
        return (-r["coverage"], math.inf if tilt is None or math.isnan(tilt) else tilt, r["index"])

    return sorted(ok, key=key)
