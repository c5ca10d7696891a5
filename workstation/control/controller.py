"""One control step: linearize → tasks and constraints → QP (piqp) → Δq, checked (brief §4).

Per period, for ``k = 1..K`` re-linearizations (default K = 1, the report's scheme):

1. ``model.linearize(q_k)``: tip, Jacobians, the shaft point closest to the RCM (``StepContext``).
2. Each task (``control.tasks``) gives its weighted rows ``(A, b)``, each constraint
   (``control.constraints``) its rows or box.
3. ``Δq_k = argmin Σ ‖A Δq − b‖² + ‖W Δq‖²`` s.t. every row and box; ``q_{k+1} = q_k + Δq_k``.

Velocity and tip-speed budgets are counted from the start of the period, so K > 1 refines the
linearization without moving faster. If any solve fails, the whole step holds: ``q_next = q``
and the result says why (a failed or infeasible solve never moves the robot). A solved step is
checked on the true kinematics and shortened if the linearization let it go too far.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from workstation.control.constraints import (
    EntryCone,
    PositionLimits,
    RcmPolygon,
    ShaftRange,
    SingularityMargins,
    StepContext,
    TipSpeed,
    VelocityLimits,
)
from workstation.control.constraints.base import BoxConstraint, Fixture, RowConstraint
from workstation.control.constraints.rcm import LINEARIZATION_MARGIN, perpendicular_basis, reference_direction
from workstation.control.entry import checked_entry
from workstation.control.qp import PiqpSolver, QpProblem, QpStatus
from workstation.control.tasks import Posture, RcmCentering, Regularization, TipTracking
from workstation.control.tasks.base import DiagonalTask, RowTask
from workstation.core import FloatArray
from workstation.kinematics import RobotModel, tool_closest, tool_distance, ur5

#: Plain words for the box constraints that usually explain why the tip cannot follow.
_MEANING = {
    "singularity_margins[q3]": "elbow almost straight: the arm is at its reach",
    "singularity_margins[q5]": "wrist singularity",
    "position_limits[cable]": "snake at the end of its bending range",
    "position_limits[q3]": "elbow joint limit",
}


def _dist(a: FloatArray, b: FloatArray | None) -> float:
    if b is None:
        return 0.0
    dx, dy, dz = float(a[0] - b[0]), float(a[1] - b[1]), float(a[2] - b[2])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


#: References (paths, dragged targets) move at most this fraction of the tip speed limit, so the
#: tip can always catch up after a corner or a disturbance instead of lagging at the limit.
REFERENCE_HEADROOM = 0.9


def load_kernel() -> Any:
    """``control.kernel`` (numba), or None where numba is missing or ``WORKSTATION_JIT=0`` asks for
    the NumPy path. The first call in a process imports numba and loads (or compiles) the kernel."""
    if os.environ.get("WORKSTATION_JIT", "1") == "0":
        return None
    try:
        from workstation.control import kernel
    except ImportError:
        return None
    return kernel


class ControllerError(ValueError):
    """Invalid controller settings or inputs."""


def _default_weights() -> tuple[float, ...]:
    return (1e-4,) * 7


def _default_joint_speeds() -> tuple[float, ...]:
    return (1.0,) * 6


@dataclass(frozen=True)
class ControllerSettings:
    """Tunable parameters of the controller (SI units).

    Attributes:
        eps_m: RCM tolerance ε, the allowed distance of the shaft axis from the RCM point.
        polygon_sides: m, sides of the RCM polygon (inscribed in the ε circle).
        weights: diagonal of W, 6 joints [m/rad] then the cable [m/m].
        relinearizations: K, QP solves per control period.
        tip_speed_max_m_s: tip speed limit.
        joint_speed_max_rad_s: UR5 joint speed limits (≤ the hardware's 180 °/s).
        cable_speed_max_m_s: cable speed limit.
        entry_cone_deg: largest tilt of the shaft from the entry axis.
        rcm_centering_weight: w_c of the task keeping the shaft centered in the hole
            (``tasks.RcmCentering``); the ε polygon stays the hard bound.
        posture_weight: w_p of the task pulling the cable toward ``cable_preferred_m`` and the
            RCM toward the middle of the straight shaft (``tasks.Posture``).
        cable_preferred_m: the cable value the posture task pulls toward.
        posture_gain_per_s: k, the posture task's rate.
        posture_speed_max_m_s: cap on the posture task's pull (cable and insertion alike).
        rcm_on_snake_m: how far onto the flexible part the RCM may move [m] (0: the straight
            shaft only). Above 0 the RCM rows act on the tool's centre line point closest to the
            RCM, on the bending backbone once the snake is partly outside the hole
            (``kinematics.backbone``); the step then runs the NumPy path.
    """

    eps_m: float = 1e-3
    polygon_sides: int = 16
    weights: tuple[float, ...] = field(default_factory=_default_weights)
    relinearizations: int = 1
    tip_speed_max_m_s: float = 0.02
    joint_speed_max_rad_s: tuple[float, ...] = field(default_factory=_default_joint_speeds)
    cable_speed_max_m_s: float = 0.01
    entry_cone_deg: float = 45.0
    rcm_centering_weight: float = 0.1
    posture_weight: float = 0.3
    cable_preferred_m: float = 0.0045
    posture_gain_per_s: float = 1.0
    posture_speed_max_m_s: float = 0.003
    rcm_on_snake_m: float = 0.0

    @property
    def reference_speed_max_m_s(self) -> float:
        """Fastest a reference may move: ``REFERENCE_HEADROOM`` × the tip speed limit [m/s]."""
        return REFERENCE_HEADROOM * self.tip_speed_max_m_s

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ControllerError:
            return ControllerError(f"controller.{name}: {why}")

        if not (math.isfinite(self.eps_m) and 1e-5 <= self.eps_m <= 5e-3):
            raise bad("eps_m", f"must be in [1e-5, 5e-3] m, got {self.eps_m}")
        if not (isinstance(self.polygon_sides, int) and 3 <= self.polygon_sides <= 64):
            raise bad("polygon_sides", f"must be an integer in [3, 64], got {self.polygon_sides!r}")
        w = np.asarray(self.weights, dtype=float)
        if w.shape != (7,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise bad("weights", f"need 7 finite non-negative numbers, got {self.weights}")
        if not (isinstance(self.relinearizations, int) and 1 <= self.relinearizations <= 5):
            raise bad("relinearizations", f"must be an integer in [1, 5], got {self.relinearizations!r}")
        if not (math.isfinite(self.tip_speed_max_m_s) and 0 < self.tip_speed_max_m_s <= 0.1):
            raise bad("tip_speed_max_m_s", f"must be in (0, 0.1] m/s, got {self.tip_speed_max_m_s}")
        js = np.asarray(self.joint_speed_max_rad_s, dtype=float)
        if js.shape != (6,) or not np.all(np.isfinite(js)) or np.any(js <= 0) or np.any(js > ur5.QD_MAX_RAD_S):
            raise bad(
                "joint_speed_max_rad_s",
                f"need 6 speeds in (0, π] rad/s, got {self.joint_speed_max_rad_s}",
            )
        if not (math.isfinite(self.cable_speed_max_m_s) and 0 < self.cable_speed_max_m_s <= 0.05):
            raise bad("cable_speed_max_m_s", f"must be in (0, 0.05] m/s, got {self.cable_speed_max_m_s}")
        if not (math.isfinite(self.entry_cone_deg) and 5 <= self.entry_cone_deg <= 80):
            raise bad("entry_cone_deg", f"must be in [5, 80] degrees, got {self.entry_cone_deg}")
        if not (math.isfinite(self.rcm_centering_weight) and 0 <= self.rcm_centering_weight <= 10):
            raise bad("rcm_centering_weight", f"must be in [0, 10], got {self.rcm_centering_weight}")
        if not (math.isfinite(self.posture_weight) and 0 <= self.posture_weight <= 1):
            raise bad("posture_weight", f"must be in [0, 1], got {self.posture_weight}")
        if not (math.isfinite(self.cable_preferred_m) and 0 <= self.cable_preferred_m <= 0.009):
            raise bad("cable_preferred_m", f"must be in [0, 0.009] m, got {self.cable_preferred_m}")
        if not (math.isfinite(self.posture_speed_max_m_s) and 0 <= self.posture_speed_max_m_s <= 0.01):
            raise bad("posture_speed_max_m_s", f"must be in [0, 0.01] m/s, got {self.posture_speed_max_m_s}")
        if not (math.isfinite(self.posture_gain_per_s) and 0 <= self.posture_gain_per_s <= 10):
            raise bad("posture_gain_per_s", f"must be in [0, 10] 1/s, got {self.posture_gain_per_s}")
        if not (math.isfinite(self.rcm_on_snake_m) and 0 <= self.rcm_on_snake_m <= 0.025):
            raise bad("rcm_on_snake_m", f"must be in [0, 0.025] m (of the 35 mm snake), got {self.rcm_on_snake_m}")


class StepResult(NamedTuple):
    """Outcome of one control step.

    Attributes:
        q_next: configuration to command (equals the input ``q`` unless ``status`` is solved).
        dq: the applied step. Shape (7,).
        status: solver status of the step (the first failing solve if any failed).
        message: why the step held, empty when solved.
        solve_us: time spent inside the QP solver(s) [µs].
        step_us: wall time of the whole step [µs].
        iterations: piqp iterations summed over re-linearizations.
        tip_m: the fitted model's tip at ``q_next`` [m], from the step's own check (None when held).
            Shape (3,).
        fixture: the virtual fixtures that bound the step (their rows active, the target projected
            onto their wall, or the step shortened for them), comma-separated; empty if none.
    """

    q_next: FloatArray
    dq: FloatArray
    status: QpStatus
    message: str
    solve_us: float
    step_us: float
    iterations: int
    tip_m: FloatArray | None = None
    fixture: str = ""

    @property
    def ok(self) -> bool:
        return self.status is QpStatus.SOLVED


class Controller:
    """The RCM-constrained differential-IK controller of the coupled robot.

    ``step`` runs compiled (``control.kernel``, numba) when the kernel loads and the controller's
    tasks, constraints and solver are the ones made here; otherwise (numba missing,
    ``WORKSTATION_JIT=0``, ``compiled=False``, or a task or constraint added) it runs the NumPy path:
    ``build`` then ``PiqpSolver.solve``. Both give the same steps (to the last bits; tested).

    Args:
        robot: coupled kinematics (knows the fitted snake model only).
        rcm_m: the RCM point ``r`` in the world [m]. Shape (3,).
        entry_axis: the entry's axis into the body (normalized here). Shape (3,).
        settings: tunables.
        compiled: False: always the NumPy path; None/True: compiled where it can (above).
        fixtures: virtual fixtures (``control.fixtures.build_fixtures``), rows after the others;
            with any, the step projects the target onto their walls, checks them after the solve
            and runs the NumPy path.
    """

    def __init__(
        self,
        robot: RobotModel,
        rcm_m: Sequence[float] | FloatArray,
        entry_axis: Sequence[float] | FloatArray,
        settings: ControllerSettings | None = None,
        compiled: bool | None = None,
        fixtures: Sequence[Fixture] = (),
    ) -> None:
        self.model = robot
        self.settings = settings or ControllerSettings()
        self._fused: Any = None
        self.fixtures: list[Fixture] = list(fixtures)
        self.set_entry(rcm_m, entry_axis)
        s = self.settings
        tool = robot.tool
        q_min = np.append(ur5.Q_MIN_RAD, 0.0)
        q_max = np.append(ur5.Q_MAX_RAD, robot.snake.q_max_m)
        self.row_constraints: list[RowConstraint] = [
            RcmPolygon(s.eps_m, s.polygon_sides),
            ShaftRange(tool.shaft_len_m, tool.shaft_margin_m, s.rcm_on_snake_m),
            EntryCone(math.radians(s.entry_cone_deg)),
            TipSpeed(s.tip_speed_max_m_s),
            *self.fixtures,
        ]
        self.box_constraints: list[BoxConstraint] = [
            PositionLimits(q_min, q_max),
            VelocityLimits(np.append(s.joint_speed_max_rad_s, s.cable_speed_max_m_s)),
            SingularityMargins(0.1),
        ]
        self.n_rows = sum(c.n_rows for c in self.row_constraints)
        #: The least-squares tasks, in the order their rows are stacked (the tip first).
        self.tasks: list[RowTask] = [
            TipTracking(),
            RcmCentering(s.rcm_centering_weight),
            Posture(
                s.posture_weight,
                s.cable_preferred_m,
                0.5 * tool.shaft_len_m,
                s.posture_gain_per_s,
                s.posture_speed_max_m_s,
            ),
        ]
        self.regularization: DiagonalTask = Regularization(s.weights)
        #: A step whose true RCM distance exceeds this is shortened. The rows' polygon has its
        #: vertices at 98 % of ε (``rcm.LINEARIZATION_MARGIN``); the guard sits halfway to ε.
        self.rcm_guard_m = s.eps_m * (1.0 - 0.5 * LINEARIZATION_MARGIN)
        self.solver = PiqpSolver(7, self.n_rows)
        kernel = load_kernel() if compiled is not False else None
        if kernel is not None:
            from workstation.control.fused import FusedStep

            if FusedStep.supports(self):
                self._fused = FusedStep(self, kernel)
                # What the kernel implements: the compiled path runs only while these are unchanged.
                self._standard = (list(self.row_constraints), list(self.box_constraints), list(self.tasks))
                self._standard_solver = self.solver

    @property
    def compiled(self) -> bool:
        """Whether ``step`` runs the compiled kernel (class docstring)."""
        if self._fused is None or self.solver is not self._standard_solver:
            return False
        rows, boxes, tasks = self._standard
        return self.row_constraints == rows and self.box_constraints == boxes and self.tasks == tasks

    def set_entry(self, rcm_m: Sequence[float] | FloatArray, entry_axis: Sequence[float] | FloatArray) -> None:
        self.rcm_m, self.entry_axis = checked_entry(rcm_m, entry_axis, ControllerError, "rcm_m", "entry_axis")
        self.m_ref = reference_direction(self.entry_axis)
        for f in self.fixtures:
            if hasattr(f, "set_entry"):
                f.set_entry(self.rcm_m, self.entry_axis)
        if self._fused is not None:
            self._fused.set_entry(self.rcm_m, self.entry_axis, self.m_ref)

    def build(
        self,
        q: FloatArray,
        q_start: FloatArray,
        tip_start: FloatArray | None,
        target_m: FloatArray,
        dt_s: float,
    ) -> tuple[QpProblem, StepContext]:
        """The QP at linearization point ``q`` (no solve).

        ``tip_start`` is the model tip at ``q_start`` (None: ``q`` is the start of the period).
        """
        st, cp = self.model.linearize(q, self.rcm_m)
        tangent = st.axis
        if self.settings.rcm_on_snake_m > 0.0 and cp.s > self.model.tool.shaft_len_m:
            tc = tool_closest(self.model, st, self.rcm_m)  # the RCM on the flexible part
            cp, tangent = tc.closest, tc.tangent
        E = perpendicular_basis(tangent, self.m_ref)
        ctx = StepContext(
            q=q,
            q_start=q_start,
            tip_start_m=st.p_tip if tip_start is None else tip_start,
            dt_s=dt_s,
            state=st,
            closest=cp,
            rcm_m=self.rcm_m,
            entry_axis=self.entry_axis,
            E=E,
            target_m=target_m,
        )
        # Each row constraint's (G, lo, hi), stacked in order (zip transposes the list of rows).
        con_G, con_lo, con_hi = zip(*[c.rows(ctx) for c in self.row_constraints], strict=False)
        G = np.concatenate(con_G)
        lo = np.concatenate(con_lo)
        hi = np.concatenate(con_hi)
        boxes = [c.box(ctx) for c in self.box_constraints]
        x_lo = boxes[0].lo
        x_hi = boxes[0].hi
        for b in boxes[1:]:
            x_lo = np.maximum(x_lo, b.lo)
            x_hi = np.minimum(x_hi, b.hi)
        # The tasks' weighted rows (A, b), stacked in order, and the regularization's diagonal.
        task_A, task_b = zip(*[t.rows(ctx) for t in self.tasks], strict=False)
        J = np.concatenate(task_A)
        d = np.concatenate(task_b)
        W = self.regularization.weights(ctx)
        prob = QpProblem(J=J, dpos=d, W=W, G=G, lo=lo, hi=hi, x_lo=x_lo, x_hi=x_hi)
        return prob, ctx

    def step(self, q: FloatArray, target_m: FloatArray, dt_s: float) -> StepResult:
        """One control period from ``q`` toward the tip target ``target_m`` [m] (world)."""
        t0 = time.perf_counter()
        q0 = np.asarray(q, dtype=float)
        target = np.asarray(target_m, dtype=float)
        if q0.shape != (7,) or target.shape != (3,):
            return self.hold(q0, QpStatus.INVALID, "q must be 7 and the target 3 finite numbers", t0)
        if not (math.isfinite(dt_s) and dt_s > 0):
            return self.hold(q0, QpStatus.INVALID, f"dt must be a positive period [s], got {dt_s}", t0)
        if self._fused is not None and self.compiled:
            return self._fused.step(self, q0, target, dt_s, t0)
        if not math.isfinite(float(q0 @ q0) + float(target @ target)):
            return self.hold(q0, QpStatus.INVALID, "q must be 7 and the target 3 finite numbers", t0)
        fixtures = self.fixtures
        bound: list[str] = []
        if fixtures:  # a target beyond a wall: toward the nearest allowed point, so the tip slides
            for f in fixtures:
                target, moved_by = f.project(target)
                bound += moved_by
        qk = q0
        tip_start: FloatArray | None = None
        solve_us = 0.0
        iters = 0
        for _ in range(self.settings.relinearizations):
            prob, ctx = self.build(qk, q0, tip_start, target, dt_s)
            tip_start = ctx.tip_start_m
            res = self.solver.solve(prob)
            solve_us += res.solve_us
            iters += res.iterations
            if not res.ok:
                return self.hold(q0, res.status, res.message, t0, solve_us, iters)
            qk = qk + res.dq
        if fixtures:
            bound += self._active_fixtures(prob, res.dq)
        # The RCM and tip-speed rows are exact to first order in Δq. If the true RCM distance at
        # the result exceeds the guard (and grew), or the true tip moved faster than the limit, or
        # the model tip went past a fixture's limit (and further than it was), shorten the step:
        # every row is linear, so α·Δq stays feasible, and the second-order error shrinks like α².
        d, tip = self._rcm_check(qk)
        v_dt = self.settings.tip_speed_max_m_s * dt_s
        exc = [f.excess_m(qk, tip) for f in fixtures]
        if d > self.rcm_guard_m or _dist(tip, tip_start) > v_dt or any(e > 0.0 for e in exc):
            flex = self.settings.rcm_on_snake_m > 0.0
            d0 = self._rcm_check(q0)[0] if flex else self.model.rcm_distance(q0, self.rcm_m)
            assert tip_start is not None
            exc0 = [f.excess_m(q0, tip_start) for f in fixtures]
            step = qk - q0
            alpha = 1.0

            def past(exc: list[float]) -> list[str]:
                return [f.name for f, e, e0 in zip(fixtures, exc, exc0, strict=True) if e > 0.0 and e > e0]

            while (d > self.rcm_guard_m and d > d0) or _dist(tip, tip_start) > v_dt or past(exc):
                bound += past(exc)
                alpha *= 0.5
                if alpha < 0.1:
                    names = past(exc)
                    if names:
                        msg = f"no step keeps the tip within the fixture {', '.join(names)}"
                    else:
                        msg = f"no step keeps the RCM within ε and the tip speed (RCM distance {d * 1e3:.4f} mm)"
                    return self.hold(q0, QpStatus.NUMERICS, msg, t0, solve_us, iters)
                qk = q0 + alpha * step
                d, tip = self._rcm_check(qk)
                exc = [f.excess_m(qk, tip) for f in fixtures]
        res_ok = self.solved(q0, qk, tip, solve_us, iters, t0)
        if bound:
            return res_ok._replace(fixture=",".join(dict.fromkeys(bound)))
        return res_ok

    def allowed_target(self, target_m: FloatArray) -> FloatArray:
        """The target as the step tracks it: projected onto the fixtures' walls when beyond them [m]."""
        t = np.asarray(target_m, dtype=float)
        for f in self.fixtures:
            t, _ = f.project(t)
        return t

    def _rcm_check(self, q: FloatArray) -> tuple[float, FloatArray]:
        """``(RCM distance [m], model tip [m])`` at ``q`` on the true kinematics: from the shaft axis,
        or from the tool's centre line when the RCM may sit on the flexible part."""
        d, tip = self.model.rcm_distance_and_tip(q, self.rcm_m)
        if self.settings.rcm_on_snake_m > 0.0:
            d = tool_distance(self.model, q, self.rcm_m)
        return d, tip

    def _active_fixtures(self, prob: QpProblem, dq: FloatArray, tol_m: float = 1e-9) -> list[str]:
        """Row names of the fixtures whose rows are at a bound at the solution ``dq``."""
        out: list[str] = []
        i = self.n_rows - sum(f.n_rows for f in self.fixtures)
        g = prob.G[i:] @ dq
        lo, hi = prob.lo[i:], prob.hi[i:]
        j = 0
        for f in self.fixtures:
            for name in f.row_names():
                if hi[j] - g[j] < tol_m or g[j] - lo[j] < tol_m:
                    out.append(name)
                j += 1
        return out

    def solved(
        self, q0: FloatArray, q_next: FloatArray, tip: FloatArray, solve_us: float, iters: int, t0: float
    ) -> StepResult:
        """The result of a solved step from ``q0`` to ``q_next`` with the model tip ``tip`` there
        (both kept, not copied)."""
        return StepResult(
            q_next=q_next,
            dq=q_next - q0,
            status=QpStatus.SOLVED,
            message="",
            solve_us=solve_us,
            step_us=(time.perf_counter() - t0) * 1e6,
            iterations=iters,
            tip_m=tip,
        )

    def binding(self, q: FloatArray, target_m: FloatArray, dt_s: float, tol: float = 1e-9) -> list[str]:
        """Names of the constraints active at this step's solution (diagnostics, not the hot path).

        Box constraints are named per coordinate, e.g. ``velocity_limits[q3]``; rows by their
        constraint's name. Empty when nothing binds or the solve fails.
        """
        q = np.asarray(q, dtype=float)
        prob, ctx = self.build(q, q, None, np.asarray(target_m, dtype=float), dt_s)
        res = self.solver.solve(prob)
        if not res.ok:
            return [f"solver: {res.status.value}"]
        names: list[str] = []
        g = prob.G @ res.dq
        i = 0
        for c in self.row_constraints:
            sl = slice(i, i + c.n_rows)
            i += c.n_rows
            if np.any(np.abs(g[sl] - prob.hi[sl]) < tol) or np.any(np.abs(g[sl] - prob.lo[sl]) < tol):
                names.append(c.name)
        labels = [f"q{j + 1}" for j in range(6)] + ["cable"]
        for b in self.box_constraints:
            box = b.box(ctx)
            for j in range(7):
                if abs(res.dq[j] - box.hi[j]) < tol or abs(res.dq[j] - box.lo[j]) < tol:
                    name = f"{b.name}[{labels[j]}]"
                    names.append(f"{name} ({_MEANING[name]})" if name in _MEANING else name)
        return names

    def hold(
        self,
        q: FloatArray,
        status: QpStatus,
        message: str,
        t0: float,
        solve_us: float = 0.0,
        iters: int = 0,
    ) -> StepResult:
        """A held step: ``q_next = q`` (a copy), ``dq = 0``, and why."""
        q_safe = q if q.shape == (7,) else np.zeros(7)
        return StepResult(
            q_next=q_safe.copy(),
            dq=np.zeros(7),
            status=status,
            message=message,
            solve_us=solve_us,
            step_us=(time.perf_counter() - t0) * 1e6,
            iterations=iters,
        )
