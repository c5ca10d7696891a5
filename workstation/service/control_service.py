"""The control service: one fixed-rate loop that owns the robot (docs/control-loop.md).

Per period ``T = 1 / rate_hz``: apply the requests other threads posted, ``read()`` the robot
(a lost link or robot fault disables motion at once), move the reference ``p_ref`` (toward the
posted goal at most ``v_max · T``, or along a running path: ``control.reference``), step the
controller while enabled (a failed step holds the last commanded ``q`` and the reference), and
publish an immutable ``Snapshot``. While disabled the reference follows the model tip, so
enabling never jumps.

Threading: the loop thread alone calls the drivers and the controller; the public methods (the
``port.ControlPort`` contract) post requests under a short lock the loop takes once per period.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from workstation.control import Controller, ControllerSettings, PathReference, Polyline, toward
from workstation.core import DEFAULT_ANATOMY, Anatomy, FloatArray, Mode, Snapshot, read_only, try_fifo
from workstation.hardware import RobotIO, SimArm, SimCable
from workstation.kinematics import RobotModel, load_default
from workstation.service.docking import DEFAULT_INSERTION_M, docked_q
from workstation.service.errors import ServiceError, checked_rate
from workstation.service.lease import ControlLease

#: Snapshots kept for ``snapshots_since`` (8 s at 500 Hz).
HISTORY_LEN = 4096


@dataclass
class _Path:
    """A posted path; the loop starts its reference (from its own) at the first enabled period."""

    line: Polyline
    speed_m_s: float
    id: int = 0
    reference: PathReference | None = None

    @property
    def progress(self) -> float:
        return 0.0 if self.reference is None else self.reference.progress


class ControlService:
    """The fixed-rate control loop and its request interface.

    Args:
        rate_hz: loop rate (125 Hz CB3, 500 Hz e-Series).
        anatomy: the cup, holes and lesion.
        hole_index: screw hole to dock into at start.
        insertion_m: straight shaft beyond the hole at docking [m].
        settings: controller settings (the controller's defaults if None).
        spin_s: the loop sleeps until this long before each deadline, then spins [s]
            (trades CPU for timing precision; 0 = sleep only).
        record_periods: keep every measured period (for the jitter benchmark).
        q0: start configuration, shape (7,) (default: docked into ``hole_index``; docking takes
            seconds, so callers that already know it pass it). Simulation only.
        robot_io: the arm and cable drivers (connected); default: simulated arm + cable at
            ``q0``. With a hardware robot the start configuration is what it measures, and
            re-docking is refused (it would move the tool out of the bone).
    """

    def __init__(
        self,
        rate_hz: float = 125.0,
        anatomy: Anatomy = DEFAULT_ANATOMY,
        hole_index: int | None = None,
        insertion_m: float = DEFAULT_INSERTION_M,
        settings: ControllerSettings | None = None,
        spin_s: float = 0.0003,
        record_periods: bool = False,
        q0: Sequence[float] | None = None,
        robot_io: RobotIO | None = None,
    ) -> None:
        self.rate_hz = checked_rate(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.anatomy = anatomy
        self.holes = anatomy.holes()
        self.insertion_m = insertion_m
        self.spin_s = spin_s
        self.model = RobotModel(load_default())
        idx = anatomy.lesion_hole if hole_index is None else hole_index
        self._check_hole(idx)
        self._hole_index = idx
        hole = self.holes[idx]
        self._settings = settings or ControllerSettings()
        self.controller = Controller(self.model, hole.point_m, hole.axis, self._settings)
        if robot_io is not None:
            q0 = robot_io.read().q.tolist()
        start_q = docked_q(idx, insertion_m, anatomy) if q0 is None else np.asarray(q0, dtype=float)
        if q0 is not None and robot_io is None:
            if start_q.shape != (7,) or not np.all(np.isfinite(start_q)):
                raise ServiceError(f"q0 must be 7 finite numbers, got {q0}")
            d = self.model.rcm_distance(start_q, np.asarray(hole.point_m))
            if d > self._settings.eps_m:
                raise ServiceError(
                    f"q0 is not docked in {hole.name}: its shaft passes {d * 1e3:.2f} mm from the hole's center "
                    f"(ε = {self._settings.eps_m * 1e3:.2f} mm)"
                )
        if robot_io is None:
            robot_io = RobotIO(SimArm(start_q[:6]), SimCable(float(start_q[6])), self.model)
            robot_io.connect()
        self.robot_io = robot_io
        self.hardware = robot_io.kind != "sim"
        self._q_cmd: FloatArray | None = None  # last commanded configuration (loop-owned)
        self._was_enabled = False
        self._fault = ""
        self._links = ("ready", "ready")

        self._lock = threading.Lock()
        # Requests (written under the lock by any thread, consumed by the loop).
        self._lease = ControlLease()
        self._enabled = False
        self._estop = False
        self._goal: FloatArray | None = None
        self._path: _Path | None = None
        self._pending_entry: tuple[int, FloatArray] | None = None
        self._pending_controller: Controller | None = None
        self._path_seq = 0
        self._path_ended: dict[int, tuple[str, float]] = {}
        # Loop-owned state.
        st = self.robot_io.read()
        model_tip = self.model.evaluate(np.array(st.q)).p_tip
        self._ref = np.array(model_tip)
        self._seq = 0
        self._held = 0
        self._t_start = time.perf_counter()
        self._last_tick: float | None = None
        self._periods: deque[float] = deque(maxlen=max(2, int(self.rate_hz)))
        self.period_log: list[float] | None = [] if record_periods else None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._pre_tick: list[Callable[[], None]] = []
        #: How the loop thread is scheduled ("normal", "SCHED_FIFO 40", or why that was refused).
        self.scheduling = "not started"
        self._history: deque[Snapshot] = deque(maxlen=HISTORY_LEN)
        #: Who pressed the e-stop last (None: a local caller).
        self.estop_by: str | None = None
        self._snapshot = self._make_snapshot(st.q, st.tip_m, model_tip, None, "none", "", 0.0, 0.0, Mode.DISABLED)

    # ---------------------------------------------------------------- reading -----------------
    def snapshot(self) -> Snapshot:
        """The latest published state (never blocks)."""
        return self._snapshot

    def snapshots_since(self, seq: int) -> list[Snapshot]:
        """Every published snapshot with ``seq`` greater than ``seq``, oldest first (for recorders).

        Only the last ``HISTORY_LEN`` periods are kept: a reader that falls further behind sees a
        gap in ``seq`` (and should say so). Never blocks the loop.
        """
        hist = list(self._history)  # a copy: the loop may append meanwhile
        if not hist or hist[-1].seq <= seq:
            return []
        first = hist[0].seq
        return hist[max(0, seq + 1 - first) :]

    @property
    def holder(self) -> str | None:
        return self._lease.holder

    @property
    def settings(self) -> ControllerSettings:
        return self._settings

    # ---------------------------------------------------------------- lease -------------------
    def take_control(self, client_id: str) -> None:
        """Take the control lease; raises ``NotHolderError`` if another client holds it."""
        with self._lock:
            self._lease.take(client_id)

    def release_control(self, client_id: str) -> None:
        """Give the lease back; motion is disabled and a running path stops."""
        with self._lock:
            self._lease.release(client_id)
            self._stop_motion_locked()

    def client_disconnected(self, client_id: str) -> None:
        """A client went away: if it held control, release it and stop motion."""
        with self._lock:
            if self._lease.client_disconnected(client_id):
                self._stop_motion_locked()

    def _stop_motion_locked(self) -> None:
        """Disable motion and forget the path and the goal (under the lock)."""
        self._enabled = False
        self._drop_path_locked()
        self._goal = None

    def _drop_path_locked(self, outcome: str = "stopped") -> None:
        """Forget the running path (under the lock), remembering how it ended and how far it got."""
        path = self._path
        if path is None:
            return
        fraction = 1.0 if outcome == "done" else path.progress
        self._path_ended[path.id] = (outcome, fraction)
        while len(self._path_ended) > 256:  # bounded: the oldest outcomes go first
            del self._path_ended[next(iter(self._path_ended))]
        self._path = None

    def path_outcome(self, path_id: int) -> tuple[str, float] | None:
        """How an ended path ended: ``("done" | "stopped", fraction done)``; None if it has not ended
        (or is unknown, or too old to be remembered)."""
        with self._lock:
            return self._path_ended.get(path_id)

    # ---------------------------------------------------------------- motion ------------------
    def enable(self, client_id: str) -> None:
        """Enable motion (the holder only). Refused, with the reason, while the e-stop is latched,
        while a link or the robot forbids motion (``Robot.motion_refusal``: lost link, protective
        stop, drive fault, measured joints off the model), or when the shaft is not in the hole."""
        with self._lock:
            self._lease.require(client_id)
            if self._estop:
                raise ServiceError("e-stop is latched: reset it first")
        why = self.robot_io.motion_refusal(self._q_cmd)
        if why:
            raise ServiceError(f"cannot enable motion: {why}; reset once it is cleared")
        q = self.robot_io.read().q
        hole = self.holes[self._hole_index]
        d = self.model.rcm_distance(np.asarray(q), np.asarray(hole.point_m))
        if d > self._settings.eps_m:
            raise ServiceError(
                f"cannot enable motion: the shaft passes {d * 1e3:.2f} mm from {hole.name}'s center "
                f"(ε = {self._settings.eps_m * 1e3:.2f} mm): the tool is not docked"
            )
        with self._lock:
            self._lease.require(client_id)
            if self._estop:
                raise ServiceError("e-stop is latched: reset it first")
            self._enabled = True

    def disable(self, client_id: str) -> None:
        """Disable motion (the holder only): the robot stops where it is."""
        with self._lock:
            self._lease.require(client_id)
            self._stop_motion_locked()

    def estop(self, client_id: str | None = None) -> None:
        """Stop at once and latch (anyone may press it): disables motion and drops targets/paths."""
        with self._lock:
            self._estop = True
            self._stop_motion_locked()
            self.estop_by = client_id

    def reset_estop(self, client_id: str) -> None:
        """Clear the e-stop latch and try to clear driver faults (the holder only; may block while a
        lost link reconnects); motion stays disabled until ``enable``."""
        with self._lock:
            self._lease.require(client_id)
            self._estop = False
        if self.robot_io.read().fault:
            self.robot_io.reset()

    def set_target(self, client_id: str, target_m: Sequence[float] | FloatArray) -> None:
        """Post a tip target [m] (world); stops a running path. The reference moves toward it."""
        p = np.asarray(target_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ServiceError(f"target must be 3 finite numbers [m], got {target_m}")
        with self._lock:
            self._lease.require(client_id)
            self._goal = p.copy()
            self._drop_path_locked()

    def run_path(
        self,
        client_id: str,
        points_m: FloatArray | Sequence[Sequence[float]],
        speed_m_s: float | None = None,
        closed: bool = False,
    ) -> int:
        """Run a polyline path once: approach its first point, then follow it at ``speed_m_s``.

        The speed is capped at the reference speed limit (90 % of the tip speed limit; default:
        that cap). Returns the
        path's id (1, 2, ...; ``Snapshot.path_id`` while it runs, then ``path_outcome``).
        """
        vmax = self._settings.reference_speed_max_m_s
        v = vmax if speed_m_s is None else float(speed_m_s)
        if not (math.isfinite(v) and v > 0):
            raise ServiceError(f"path speed must be positive [m/s], got {speed_m_s}")
        try:
            line = Polyline.through(np.asarray(points_m, dtype=float), closed=closed)
        except ValueError as exc:
            raise ServiceError(str(exc)) from None
        with self._lock:
            self._lease.require(client_id)
            self._drop_path_locked()
            self._path_seq += 1
            self._path = _Path(line, min(v, vmax), self._path_seq)
            self._goal = None
            return self._path_seq

    def stop_path(self, client_id: str) -> None:
        """Stop a running path; the reference stays where it is."""
        with self._lock:
            self._lease.require(client_id)
            self._drop_path_locked()
            self._goal = None

    # ---------------------------------------------------------------- configuration -----------
    def redock(self, client_id: str, hole_index: int) -> None:
        """Dock into another screw hole (the holder only, and only while motion is disabled).

        Runs the docking IK in the caller's thread (seconds, first time per hole); the loop then
        switches the controller's RCM and moves the simulated arm to the docked configuration.
        """
        self._check_hole(hole_index)
        with self._lock:
            self._lease.require(client_id)
            if self._enabled:
                raise ServiceError("disable motion before re-docking")
        if self.hardware:
            raise ServiceError(
                "re-docking would move the tool out of the bone: with the real robot, bring it to the new "
                "hole with the teach pendant and restart the workstation"
            )
        q = docked_q(hole_index, self.insertion_m, self.anatomy)
        with self._lock:
            self._lease.require(client_id)
            if self._enabled:
                raise ServiceError("disable motion before re-docking")
            self._pending_entry = (hole_index, q)
            self._drop_path_locked()
            self._goal = None

    def update_settings(self, client_id: str, **changes: float | int) -> ControllerSettings:
        """Change controller settings (e.g. ``tip_speed_max_m_s``, ``eps_m``, ``polygon_sides``).

        Validated by ``ControllerSettings``; the new controller is built here and swapped in by
        the loop at the next period boundary. Returns the new settings.
        """
        with self._lock:
            self._lease.require(client_id)
        try:
            new = replace(self._settings, **changes)  # type: ignore[arg-type]
        except (ValueError, TypeError) as exc:
            raise ServiceError(str(exc)) from None
        hole = self.holes[self._pending_entry[0] if self._pending_entry else self._hole_index]
        ctrl = Controller(self.model, hole.point_m, hole.axis, new)
        with self._lock:
            self._settings = new
            self._pending_controller = ctrl
        return new

    def _check_hole(self, hole_index: int) -> None:
        if not (isinstance(hole_index, int) and 0 <= hole_index < len(self.holes)):
            raise ServiceError(f"hole index must be in 0..{len(self.holes) - 1}, got {hole_index!r}")

    # ---------------------------------------------------------------- the loop ----------------
    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Call ``fn(snapshot)`` on the loop thread after each period (must be ~µs; tests only)."""
        self._listeners.append(fn)

    def add_pre_tick(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` on the loop thread at the start of each period, before requests are read
        (the control process uses it for the shared-memory e-stop flag; must be ~µs)."""
        self._pre_tick.append(fn)

    def tick(self, now_s: float | None = None) -> Snapshot:
        """Run one period (the loop calls this; tests may call it directly without the thread)."""
        for pre in self._pre_tick:
            pre()
        now = time.perf_counter() if now_s is None else now_s
        if self._last_tick is not None:
            self._periods.append(now - self._last_tick)
            if self.period_log is not None:
                self.period_log.append(now - self._last_tick)
        self._last_tick = now
        dt = self.period_s
        with self._lock:
            estop = self._estop
            enabled = self._enabled and not estop
            goal = self._goal
            path = self._path
            entry = self._pending_entry
            self._pending_entry = None
            new_ctrl = self._pending_controller
            self._pending_controller = None
            vmax = self._settings.reference_speed_max_m_s
        if entry is not None:
            idx, q_dock = entry
            hole = self.holes[idx]
            self._hole_index = idx
            self.controller.set_entry(hole.point_m, hole.axis)
            self.robot_io.place(q_dock)
            self._q_cmd = None
        if new_ctrl is not None:
            self.controller = new_ctrl
            self.controller.set_entry(self.holes[self._hole_index].point_m, self.holes[self._hole_index].axis)
        if estop and self.estop_by != "control link lost":  # robot-side too (an orderly shutdown closes instead)
            self.robot_io.latch_estop()
        st = self.robot_io.read()
        q = np.array(st.q)
        if st.fault and enabled:  # a link or the robot forbids motion: stop commanding at once
            with self._lock:
                self._stop_motion_locked()
            enabled = False
        self._fault = st.fault
        if self._was_enabled and not enabled:
            self.robot_io.hold()  # the arm's servo stops where it is, the cable halts
            self._q_cmd = None
        self._was_enabled = enabled
        res = None
        target = self._ref.copy()
        if not enabled:
            mode = Mode.ESTOP if estop else (Mode.FAULT if st.fault else Mode.DISABLED)
            self._ref = self.model.evaluate(q).p_tip.copy()
            target = self._ref.copy() if goal is None else goal
        else:
            path_ref = None
            if path is not None:
                if path.reference is None:  # the path starts from where the reference is now
                    path.reference = PathReference(self._ref, path.line, path.speed_m_s, dt)
                path_ref = path.reference
            ref_next, target = self._next_reference(goal, path_ref, vmax, dt)
            mode = Mode.PATH if path is not None else (Mode.IDLE if goal is None else Mode.TRACKING)
            res = self.controller.step(q, ref_next, dt)
            if res.ok:
                self._ref = ref_next
                if path_ref is not None:
                    path_ref.advance()
                self.robot_io.command(res.q_next)
                self._q_cmd = np.array(res.q_next)
                st = self.robot_io.read()
                q = np.array(st.q)
                if path_ref is not None and path_ref.done:
                    with self._lock:
                        if self._path is path:
                            self._drop_path_locked("done")
                            self._goal = self._ref.copy()
            else:
                self._held += 1
                mode = Mode.HOLD
                if self._q_cmd is not None:  # hold still: the same target again, never a jump
                    self.robot_io.command(self._q_cmd)
            if mode is Mode.TRACKING and goal is not None and float(np.linalg.norm(goal - self._ref)) < 1e-12:
                mode = Mode.IDLE
        model_tip = self.model.evaluate(q).p_tip
        status = "none" if res is None else res.status.value
        self._links = (st.arm.link.value, st.cable.link.value)
        snap = self._make_snapshot(
            st.q,
            st.tip_m,
            model_tip,
            target,
            status,
            "" if res is None else res.message,
            0.0 if res is None else res.solve_us,
            0.0 if res is None else res.step_us,
            mode,
            path,
            now,
        )
        self._snapshot = snap
        self._history.append(snap)
        for fn in self._listeners:
            fn(snap)
        return snap

    def _next_reference(
        self, goal: FloatArray | None, path: PathReference | None, vmax: float, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """The next reference and the goal it moves toward (a path's first point while approaching it).

        Goal following moves at most ``vmax · dt``; a path gives its next period's point
        (``PathReference.next_point``; the caller advances it only after a solved step)."""
        ref = self._ref
        if path is None:
            g = ref if goal is None else goal
            return toward(ref, g, vmax * dt), g
        pt = path.next_point()
        return pt.point_m, (path.line.at(0.0) if pt.phase == "approach" else pt.point_m)

    def _make_snapshot(
        self,
        q: FloatArray,
        tip: FloatArray,
        model_tip: FloatArray,
        target: FloatArray | None,
        status: str,
        message: str,
        solve_us: float,
        step_us: float,
        mode: Mode,
        path: _Path | None = None,
        now: float | None = None,
    ) -> Snapshot:
        hole = self.holes[self._hole_index]
        periods = self._periods
        progress = 0.0 if path is None else path.progress
        ref = self._ref
        seq = self._seq
        self._seq += 1
        return Snapshot(
            seq=seq,
            t_s=(time.perf_counter() if now is None else now) - self._t_start,
            q=read_only(q),
            tip_m=read_only(tip),
            model_tip_m=read_only(model_tip),
            target_m=read_only(ref if target is None else target),
            reference_m=read_only(ref),
            tip_error_m=float(np.linalg.norm(np.asarray(tip) - ref)),
            rcm_m=read_only(hole.point_m),
            entry_axis=read_only(hole.axis),
            rcm_distance_m=self.model.rcm_distance(np.asarray(q), np.asarray(hole.point_m)),
            eps_m=self.controller.settings.eps_m,
            cable_m=float(q[6]),
            status=status,
            message=message,
            solve_us=solve_us,
            step_us=step_us,
            period_s=periods[-1] if periods else 0.0,
            period_mean_s=sum(periods) / len(periods) if periods else 0.0,
            period_max_s=max(periods) if periods else 0.0,
            rate_hz=self.rate_hz,
            mode=mode.value,
            enabled=self._enabled,
            estop=self._estop,
            holder=self._lease.holder,
            hole_index=self._hole_index,
            path_progress=progress,
            tip_speed_m_s=self._settings.tip_speed_max_m_s,
            held_steps=self._held,
            path_id=0 if path is None else path.id,
            arm_link=self._links[0],
            cable_link=self._links[1],
            fault=self._fault,
            wall_s=time.time(),
            hardware=self.hardware,
        )

    def start(self, fifo_priority: int | None = None) -> None:
        """Start the loop thread (idempotent).

        Args:
            fifo_priority: if given, the loop thread asks for ``SCHED_FIFO`` at this priority
                (1..99); if the OS refuses, it runs at normal priority and ``scheduling`` says why.
        """
        if self._thread is not None:
            return
        self._stop.clear()
        started = threading.Event()

        def run() -> None:
            self.scheduling = try_fifo(fifo_priority)
            started.set()
            self._run()

        self._thread = threading.Thread(target=run, name="control-loop", daemon=True)
        self._thread.start()
        started.wait(1.0)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the loop thread and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        """Absolute-deadline schedule: period k starts at ``t0 + k T``; a late period is not made up."""
        T = self.period_s
        spin = self.spin_s
        t0 = time.perf_counter()
        self._t_start = t0
        self._last_tick = None
        k = 0
        while not self._stop.is_set():
            self.tick()
            k += 1
            deadline = t0 + k * T
            now = time.perf_counter()
            if now > deadline:  # missed: skip to the next free slot
                k = int((now - t0) / T) + 1
                deadline = t0 + k * T
            rest = deadline - now - spin
            if rest > 0:
                time.sleep(rest)
            while time.perf_counter() < deadline:
                pass
