"""The control service: one fixed-rate loop that owns the robot (docs/control-loop.md).

Per period ``T = 1 / rate_hz``: apply the requests other threads posted, ``read()`` the robot
(a lost link or robot fault disables motion at once), move the reference ``p_ref`` (toward the
posted goal at most ``v_max · T``, or along a running path: ``control.reference``), step the
controller while enabled (a failed step holds the last commanded ``q`` and the reference), and
publish an immutable ``Snapshot``. While disabled the reference follows the model tip, so
enabling never jumps. An exception in any stage of a period holds the robot, shows as a fault
(mode "fault", the exception's message) that refuses enabling until reset, and the loop goes on.
Deadman: while enabled, a holder silent (no command, no ``heartbeat``) for longer than
``deadman_s`` gets motion disabled by the loop itself (``lease.DEADMAN_S``).

Threading: the loop thread alone calls the drivers and the controller; the public methods (the
``port.ControlPort`` contract) post requests under a short lock the loop takes once per period.

With a tip sensor (a simulated world's), ``control.TipCorrection`` corrects the tip the controller
tracks every period; a robot that docks by hand (a simulated world) has its hole registered from
the model at the docked pose (``docs/world.md``).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from workstation.control import (
    Controller,
    ControllerSettings,
    FixtureError,
    FixtureSpec,
    PathReference,
    PivotError,
    PivotFit,
    Polyline,
    TipCorrection,
    build_fixtures,
    calibrated_tool,
    dock,
    fit_pivot_q,
    pivot_axes,
    toward,
)
from workstation.core import (
    DEFAULT_ANATOMY,
    Anatomy,
    ClosedSurface,
    FloatArray,
    Mode,
    Snapshot,
    anatomy_lesion,
    read_only,
    try_fifo,
)
from workstation.hardware import RobotIO, SimArm, SimCable
from workstation.kinematics import RobotModel, load_default
from workstation.service.docking import DEFAULT_INSERTION_M, docked_q
from workstation.service.errors import ServiceError, checked_rate
from workstation.service.lease import DEADMAN_S, ControlLease

#: Snapshots kept for ``snapshots_since`` (8 s at 500 Hz).
HISTORY_LEN = 4096
#: A fixture is not turned on while the tip is farther than this past its limit [m].
FIXTURE_START_SLACK_M = 5e-4

#: The e-stop reason of an orderly shutdown (``Workstation.close``).
SHUTDOWN = "shutdown"


def _shutting_down(estop_by: str | None) -> bool:
    """An e-stop latched by a shutdown or a lost control link: the links are closed next
    (servoStop, the drive halts), so the robot side is not latched (a protective stop would
    need unlocking at the next start)."""
    return estop_by in (SHUTDOWN, "control link lost") or (estop_by or "").endswith(": shutting down")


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
        deadman_s: while enabled, motion is disabled once the holder has sent no command or
            heartbeat for this long [s] (None: no deadman, for ticks driven by hand in tests).
        clock: the clock of the periods and the holder's heartbeats [s] (tests inject one).
        lesion: the lesion wall (default: the anatomy's ellipsoid); the snapshot's distances and
            the lesion fixtures use it.
        fixtures: the virtual fixtures on at the start (default none; ``set_fixtures``).
        pivot_poses, pivot_tilt_deg: docking by hand (a simulated world) pivots the shaft in the
            hole through this many poses tilted this far [deg] around its axis, fits the pivot point
            and moves the tool model so its shaft passes through it (``control.pivot_calibration``;
            0 poses: none; else at least 3, tilt 5–40°). Only at the start: re-docking registers a
            hole with the tool as calibrated then.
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
        lesion: ClosedSurface | None = None,
        fixtures: FixtureSpec | None = None,
        deadman_s: float | None = DEADMAN_S,
        clock: Callable[[], float] = time.perf_counter,
        pivot_poses: int = 8,
        pivot_tilt_deg: float = 30.0,
    ) -> None:
        self.rate_hz = checked_rate(rate_hz)
        if deadman_s is not None and not (math.isfinite(deadman_s) and deadman_s > 0):
            raise ServiceError(f"deadman_s must be positive [s] or None, got {deadman_s}")
        self.deadman_s = deadman_s
        if not (pivot_poses == 0 or 3 <= pivot_poses <= 24):
            raise ServiceError(f"pivot_poses must be 0 (none) or 3..24, got {pivot_poses!r}")
        if not (math.isfinite(pivot_tilt_deg) and 5.0 <= pivot_tilt_deg <= 40.0):
            raise ServiceError(f"pivot_tilt_deg must be in 5..40 [deg], got {pivot_tilt_deg!r}")
        #: The pivot calibration made at docking by hand (None: none made).
        self.pivot: PivotFit | None = None
        self._clock = clock
        self.lesion = lesion if lesion is not None else anatomy_lesion(anatomy)
        self._fixture_spec = fixtures if fixtures is not None else FixtureSpec()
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
        #: Holes registered by docking by hand: index → (RCM point [m], axis) from the model there.
        self._registered: dict[int, tuple[FloatArray, FloatArray]] = {}
        if robot_io is not None and robot_io.docks_by_hand:
            self._dock_by_hand(robot_io, idx, docked_q(idx, insertion_m, anatomy), (pivot_poses, pivot_tilt_deg))
        self.controller = self._controller(self._settings, *self._entry(idx), self._fixture_spec)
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
        self._correction: TipCorrection | None = None
        self._new_correction(np.asarray(robot_io.read().q))
        self._q_cmd: FloatArray | None = None  # last commanded configuration (loop-owned)
        self._was_enabled = False
        self._fault = ""
        self._links = ("ready", "ready")
        self._gaps = (0, 0.0, 0, 0.0)  # late episodes and largest gap [s]: arm, then cable
        self._died = ""  # why the loop thread stopped by itself ("" while it runs or was stopped)
        self._stage = "requests"  # the stage of the period the loop is in (named in a loop fault)

        self._lock = threading.Lock()
        # Requests (written under the lock by any thread, consumed by the loop).
        self._lease = ControlLease()
        self._enabled = False
        self._estop = False
        self._estop_gen = 0  # e-stop presses so far: a reset clears only if none came during it
        self._resetting = False  # a reset_estop is clearing the drivers: the loop does not latch them again
        self._loop_fault = ""  # an exception in a period: motion refused until reset
        self._goal: FloatArray | None = None
        self._path: _Path | None = None
        self._pending_entry: tuple[int, FloatArray] | None = None
        self._pending_controller: Controller | None = None
        self._path_seq = 0
        self._path_ended: dict[int, tuple[str, float]] = {}
        self._stop_reason = ""
        # Loop-owned state.
        st = self.robot_io.read()
        model_tip = self.model.evaluate(np.array(st.q)).p_tip
        self._ref = np.array(model_tip)
        self._seq = 0
        self._held = 0
        self._t_start = self._clock()
        self._last_tick: float | None = None
        self._periods: deque[float] = deque(maxlen=max(2, int(self.rate_hz)))
        self.period_log: list[float] | None = [] if record_periods else None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._pre_tick: list[Callable[[], None]] = []
        self._estop_sources: list[Callable[[], bool | str]] = []
        self._beat_sources: list[Callable[[], float]] = []
        #: How the loop thread is scheduled ("normal", "SCHED_FIFO 40", or why that was refused).
        self.scheduling = "not started"
        self._history: deque[Snapshot] = deque(maxlen=HISTORY_LEN)
        #: Who pressed the e-stop last (None: a local caller).
        self.estop_by: str | None = None
        self._snapshot = self._make_snapshot(st.q, st.tip_m, model_tip, None, "none", "", 0.0, 0.0, Mode.DISABLED)
        self._check_fixtures_start(self.controller)

    # ---------------------------------------------------------------- reading -----------------
    def snapshot(self) -> Snapshot:
        """The latest published state (never blocks); if the loop thread is gone without ``stop``,
        that state with motion off and the reason in ``fault``."""
        snap = self._snapshot
        thread = self._thread
        if thread is not None and not thread.is_alive() and not self._stop.is_set():
            why = self._died or "the control loop thread is not running"
            return replace(snap, mode=Mode.FAULT.value, enabled=False, fault=why)
        return snap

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
            self._lease.take(client_id, self._clock())

    def release_control(self, client_id: str) -> None:
        """Give the lease back; motion is disabled and a running path stops."""
        with self._lock:
            self._lease.release(client_id)
            self._stop_motion_locked(f"{client_id} released control")

    def client_disconnected(self, client_id: str) -> None:
        """A client went away: if it held control, release it and stop motion."""
        with self._lock:
            if self._lease.client_disconnected(client_id):
                self._stop_motion_locked(f"{client_id} went away")

    def heartbeat(self, client_id: str) -> None:
        """The holder says it is still there (every command says so too); ``NotHolderError`` for
        anyone else. While enabled, a holder silent for longer than ``deadman_s`` loses motion."""
        with self._lock:
            self._lease.require(client_id, self._clock())

    def _stop_motion_locked(self, reason: str = "") -> None:
        """Disable motion and forget the path and the goal (under the lock); ``reason`` is
        published as ``Snapshot.stop_reason`` if motion was enabled."""
        if self._enabled and reason:
            self._stop_reason = reason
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
            self._lease.require(client_id, self._clock())
            self._check_enable_locked()
        why = self.robot_io.motion_refusal(self._q_cmd)
        if why:
            raise ServiceError(f"cannot enable motion: {why}; reset once it is cleared")
        q = self.robot_io.read().q
        hole = self.holes[self._hole_index]
        d = self.model.rcm_distance(np.asarray(q), self._entry(self._hole_index)[0])
        if d > self._settings.eps_m:
            raise ServiceError(
                f"cannot enable motion: the shaft passes {d * 1e3:.2f} mm from {hole.name}'s center "
                f"(ε = {self._settings.eps_m * 1e3:.2f} mm): the tool is not docked"
            )
        with self._lock:
            self._lease.require(client_id, self._clock())
            self._check_enable_locked()
            self._enabled = True
            self._stop_reason = ""

    def _check_enable_locked(self) -> None:
        """Refuse enabling while the e-stop or a loop fault is latched, or the loop is gone (under the lock)."""
        if self._died:
            raise ServiceError(f"cannot enable motion: {self._died}; restart the workstation")
        if self._resetting:
            raise ServiceError("cannot enable motion: a reset is running (the drivers recover); enable once it is done")
        if self._estop:
            raise ServiceError("e-stop is latched: reset it first")
        if self._loop_fault:
            raise ServiceError(f"cannot enable motion: {self._loop_fault}; reset it first")

    def disable(self, client_id: str, reason: str = "") -> None:
        """Disable motion (the holder only): the robot stops where it is; ``reason`` is shown
        (default "disabled by <client_id>")."""
        with self._lock:
            self._lease.require(client_id, self._clock())
            self._stop_motion_locked(reason or f"disabled by {client_id}")

    def estop(self, client_id: str | None = None) -> None:
        """Stop at once and latch (anyone may press it): disables motion and drops targets/paths."""
        with self._lock:
            self._estop = True
            self._estop_gen += 1
            self._stop_motion_locked(f"e-stop ({client_id or 'local'})")
            self.estop_by = client_id

    def reset_estop(self, client_id: str) -> None:
        """Try to clear driver faults (may block while a lost link reconnects), then clear the
        e-stop latch and a loop fault (the holder only); motion stays disabled until ``enable``.

        The latch stays up during the driver reset, and an e-stop pressed meanwhile (counted by a
        generation number, the ``add_estop_source`` flags included) is never undone: the reset is
        then refused with ``ServiceError`` (a flag still pending when the reset began counts too)."""
        with self._lock:
            self._lease.require(client_id, self._clock())
            generation = self._estop_gen
            self._resetting = True
        try:
            if self.robot_io.read().fault:
                self.robot_io.reset()
            self._take_estop_requests()
            with self._lock:
                if self._estop_gen != generation:
                    raise ServiceError("the e-stop was pressed during the reset: it stays latched (reset again)")
                self._lease.require(client_id, self._clock())
                self._estop = False
                self._loop_fault = ""
        finally:
            with self._lock:  # with the latch cleared in the same hold, or still up (then latched again)
                self._resetting = False

    def set_target(self, client_id: str, target_m: Sequence[float] | FloatArray) -> None:
        """Post a tip target [m] (world); stops a running path. The reference moves toward it."""
        p = np.asarray(target_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ServiceError(f"target must be 3 finite numbers [m], got {target_m}")
        with self._lock:
            self._lease.require(client_id, self._clock())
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
            self._lease.require(client_id, self._clock())
            self._drop_path_locked()
            self._path_seq += 1
            self._path = _Path(line, min(v, vmax), self._path_seq)
            self._goal = None
            return self._path_seq

    def stop_path(self, client_id: str) -> None:
        """Stop a running path; the reference stays where it is."""
        with self._lock:
            self._lease.require(client_id, self._clock())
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
            self._lease.require(client_id, self._clock())
            if self._enabled:
                raise ServiceError("disable motion before re-docking")
        if self.hardware:
            raise ServiceError(
                "re-docking would move the tool out of the bone: with the real robot, bring it to the new "
                "hole with the teach pendant and restart the workstation"
            )
        q = docked_q(hole_index, self.insertion_m, self.anatomy)
        with self._lock:
            self._lease.require(client_id, self._clock())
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
            self._lease.require(client_id, self._clock())
        try:
            new = replace(self._settings, **changes)  # type: ignore[arg-type]
        except (ValueError, TypeError) as exc:
            raise ServiceError(str(exc)) from None
        ctrl = self._controller(
            new, *self._entry(self._pending_entry[0] if self._pending_entry else self._hole_index), self._fixture_spec
        )
        with self._lock:
            self._settings = new
            self._pending_controller = ctrl
        return new

    def _entry(self, idx: int) -> tuple[FloatArray, FloatArray]:
        """The RCM point [m] and axis of hole ``idx``: registered by docking by hand, else the anatomy's."""
        if idx in self._registered:
            return self._registered[idx]
        h = self.holes[idx]
        return np.asarray(h.point_m, dtype=float), np.asarray(h.axis, dtype=float)

    def _dock_by_hand(
        self, robot_io: RobotIO, idx: int, q_nominal: FloatArray, pivot: tuple[int, float] = (0, 0.0)
    ) -> None:
        """Dock by hand into hole ``idx`` and register it: the RCM point and axis are where the
        model puts the shaft at the measured docked pose (``insertion_m`` inside the hole).

        With ``pivot`` (poses, tilt [deg]; 0 poses: none), first pivot the shaft in the hole as a
        surgeon would in freedrive: at each tilt the arm cannot hold, two thirds or one third of it
        (else that pose is left out); the fitted pivot point is the RCM and the tool model is moved
        so its shaft passes through it. ``ServiceError`` if the fit refuses the poses."""
        h = self.holes[idx]
        hole, axis = np.asarray(h.point_m), np.asarray(h.axis)
        robot_io.dock_by_hand(q_nominal, hole, axis, self.insertion_m)
        q_docked = np.asarray(robot_io.read().q)
        poses, tilt = pivot
        if poses:
            qs = [q_docked]
            for k in range(poses):
                for t in (tilt, tilt * 2 / 3, tilt / 3):
                    a = pivot_axes(axis, t, poses)[k]
                    try:
                        robot_io.dock_by_hand(dock(self.model, hole, a, self.insertion_m).q, hole, a, self.insertion_m)
                    except ValueError:  # DockingError is one: the arm cannot hold this tilt
                        continue
                    qs.append(np.asarray(robot_io.read().q))
                    break
            robot_io.dock_by_hand(q_nominal, hole, axis, self.insertion_m)
            q_docked = np.asarray(robot_io.read().q)
            try:
                fit = fit_pivot_q(np.array(qs))
            except PivotError as exc:
                raise ServiceError(f"pivot calibration at docking: {exc}") from None
            depth = self.model.tool.flange_to_snakebase_m - self.insertion_m
            self.model = RobotModel(self.model.snake, calibrated_tool(self.model.tool, fit, depth))
            self.pivot = fit
            st = self.model.state(q_docked)
            self._registered[idx] = (np.array(fit.p_world_m), np.array(st.axis))
            return
        st = self.model.state(q_docked)
        self._registered[idx] = (st.p_snakebase - self.insertion_m * st.axis, np.array(st.axis))

    def _new_correction(self, q: FloatArray) -> None:
        """Start the tip correction afresh at ``q`` (a tip sensor fitted: its samples; else none)."""
        sensor = self.robot_io.tip_sensor
        self._correction = (
            None if sensor is None else TipCorrection(self.model, q, time.perf_counter(), None, sensor.frame)
        )

    @property
    def fixtures(self) -> FixtureSpec:
        """The virtual fixtures in force (the latest accepted by ``set_fixtures``)."""
        return self._fixture_spec

    def set_fixtures(self, client_id: str, spec: FixtureSpec) -> FixtureSpec:
        """Turn virtual fixtures on or off (the holder only): ``spec`` replaces the set in force.

        Refused, with nothing changed, when the tip is already more than ``FIXTURE_START_SLACK_M``
        past a fixture being turned on (it would pull the tip back at once: move it first). The new
        controller is swapped in by the loop at the next period boundary. Returns ``spec``.
        """
        if not isinstance(spec, FixtureSpec):
            raise ServiceError(f"fixtures must be a FixtureSpec, got {type(spec).__name__}")
        with self._lock:
            self._lease.require(client_id)
        try:
            ctrl = self._controller(
                self._settings, *self._entry(self._pending_entry[0] if self._pending_entry else self._hole_index), spec
            )
        except (FixtureError, ValueError) as exc:
            raise ServiceError(str(exc)) from None
        self._check_fixtures_start(ctrl)
        with self._lock:
            self._fixture_spec = spec
            self._pending_controller = ctrl
        return spec

    def _check_fixtures_start(self, ctrl: Controller) -> None:
        """Refuse fixtures the tip is already farther past than ``FIXTURE_START_SLACK_M``."""
        tip = np.asarray(self._snapshot.model_tip_m, dtype=float)
        for f in ctrl.fixtures:
            past = f.excess_m(np.asarray(self._snapshot.q, dtype=float), tip)
            if past > FIXTURE_START_SLACK_M:
                raise ServiceError(
                    f"{f.name}: the tip is {past * 1e3:.2f} mm past its limit; move it to the allowed side first"
                )

    def _controller(
        self,
        settings: ControllerSettings,
        rcm_m: Sequence[float] | FloatArray,
        axis: Sequence[float] | FloatArray,
        spec: FixtureSpec,
    ) -> Controller:
        fixtures = build_fixtures(spec, self.model, self.lesion, np.asarray(rcm_m), np.asarray(axis))
        return Controller(self.model, rcm_m, axis, settings, fixtures=fixtures)

    def _check_hole(self, hole_index: int) -> None:
        if not (isinstance(hole_index, int) and 0 <= hole_index < len(self.holes)):
            raise ServiceError(f"hole index must be in 0..{len(self.holes) - 1}, got {hole_index!r}")

    # ---------------------------------------------------------------- the loop ----------------
    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Call ``fn(snapshot)`` on the loop thread after each period (must be ~µs; tests only)."""
        self._listeners.append(fn)

    def add_pre_tick(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` on the loop thread at the start of each period, before requests are read
        (the control process watches its parent there; must be ~µs)."""
        self._pre_tick.append(fn)

    def add_estop_source(self, take: Callable[[], bool | str]) -> None:
        """Latch the e-stop whenever ``take()`` returns True, or a string: the reason (e.g. the
        shared-memory flag's, ``SHUTDOWN`` for an orderly shutdown): asked at the start of each
        period and at the end of a reset (any thread; ~µs)."""
        self._estop_sources.append(take)

    def add_beat_source(self, latest: Callable[[], float]) -> None:
        """``latest()`` is the time [s, this service's clock] of the holder's latest heartbeat sent
        past the request path (``ControlLease.beat_at``); read each period before the deadman is
        judged (loop thread; ~µs)."""
        self._beat_sources.append(latest)

    def _take_estop_requests(self) -> None:
        for take in self._estop_sources:
            if flag := take():
                self.estop(flag if isinstance(flag, str) else self.estop_by)

    def tick(self, now_s: float | None = None) -> Snapshot:
        """Run one period (the loop calls this; tests may call it directly without the thread).

        Never raises (``Exception``): a stage that raises ends the period in ``_faulted``."""
        now = self._clock() if now_s is None else now_s
        self._stage = "requests"
        try:
            return self._period(now)
        except Exception as exc:
            return self._faulted(self._stage, exc, now)

    def _period(self, now: float) -> Snapshot:
        """The period's work (``tick``); ``_stage`` names the stage it is in."""
        for pre in self._pre_tick:
            pre()
        self._take_estop_requests()
        if self._last_tick is not None:
            self._periods.append(now - self._last_tick)
            if self.period_log is not None:
                self.period_log.append(now - self._last_tick)
        self._last_tick = now
        dt = self.period_s
        with self._lock:
            for latest in self._beat_sources:
                self._lease.beat_at(latest())
            self._judge_deadman_locked(now)
            estop = self._estop
            enabled = self._enabled and not estop
            latch = estop and not self._resetting and not _shutting_down(self.estop_by)
            goal = self._goal
            path = self._path
            entry = self._pending_entry
            self._pending_entry = None
            new_ctrl = self._pending_controller
            self._pending_controller = None
            vmax = self._settings.reference_speed_max_m_s
            loop_fault = self._loop_fault
        if entry is not None:
            idx, q_dock = entry
            self._hole_index = idx
            if self.robot_io.docks_by_hand:
                self._dock_by_hand(self.robot_io, idx, q_dock)
            else:
                self.robot_io.place(q_dock)
            self.controller.set_entry(*self._entry(idx))
            self._new_correction(np.asarray(self.robot_io.read().q))
            self._q_cmd = None
        if new_ctrl is not None:
            self.controller = new_ctrl
            self.controller.set_entry(*self._entry(self._hole_index))
        if latch:  # robot-side too (a shutdown closes the links instead; a reset clears them meanwhile)
            self._stage = "latch"
            self.robot_io.latch_estop()
        self._stage = "read"
        st = self.robot_io.read()
        q = np.array(st.q)
        if st.fault and enabled:  # a link or the robot forbids motion: stop commanding at once
            with self._lock:
                self._stop_motion_locked(f"fault: {st.fault}")
            enabled = False
        self._fault = f"{loop_fault}; {st.fault}" if loop_fault and st.fault else (loop_fault or st.fault)
        if self._was_enabled and not enabled:
            self._was_enabled = False
            self._q_cmd = None
            self._stage = "command"
            self.robot_io.hold()  # the arm's servo stops where it is, the cable halts
        self._was_enabled = enabled
        res = None
        target = self._ref.copy()
        self._stage = "reference"
        offset = None if self._correction is None else self._correction.update(now, q, st.tip_samples)
        if not enabled:
            mode = Mode.ESTOP if estop else (Mode.FAULT if self._fault else Mode.DISABLED)
            self._ref = self.model.evaluate(q).p_tip + (0.0 if offset is None else offset)  # the tip it believes
            target = self._ref.copy() if goal is None else goal
        else:
            path_ref = None
            if path is not None:
                if path.reference is None:  # the path starts from where the reference is now
                    path.reference = PathReference(self._ref, path.line, path.speed_m_s, dt)
                path_ref = path.reference
            ref_next, target = self._next_reference(goal, path_ref, vmax, dt)
            mode = Mode.PATH if path is not None else (Mode.IDLE if goal is None else Mode.TRACKING)
            self._stage = "step"
            res = self.controller.step(q, ref_next if offset is None else ref_next - offset, dt)
            if res.ok:
                self._ref = ref_next
                if path_ref is not None:
                    path_ref.advance()
                self._stage = "command"
                self.robot_io.command(res.q_next)
                self._q_cmd = np.array(res.q_next)
                self._stage = "read"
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
                    self._stage = "command"
                    self.robot_io.command(self._q_cmd)
            if mode is Mode.TRACKING and goal is not None and float(np.linalg.norm(goal - self._ref)) < 1e-12:
                mode = Mode.IDLE
        self._stage = "publish"
        model_tip = self.model.evaluate(q).p_tip
        status = "none" if res is None else res.status.value
        self._links = (st.arm.link.value, st.cable.link.value)
        self._gaps = (st.arm.late, st.arm.gap_max_s, st.cable.late, st.cable.gap_max_s)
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
            "" if res is None else res.fixture,
        )
        self._snapshot = snap
        self._history.append(snap)
        self._stage = "listeners"
        for fn in self._listeners:
            fn(snap)
        return snap

    def _faulted(self, stage: str, exc: Exception, now: float) -> Snapshot:
        """End a period whose ``stage`` raised ``exc``: motion off and latched as a loop fault,
        the robot held (at the fault's onset or if it was moving), the last state published again
        with the reason. Never raises: the loop keeps its period and keeps publishing."""
        why = f"control loop error in {stage}: {type(exc).__name__}: {exc}"
        with self._lock:
            onset = not self._loop_fault
            self._stop_motion_locked(why)
        if onset or self._was_enabled:
            try:
                self.robot_io.hold()
            except Exception as hold_exc:
                why += f"; hold failed: {type(hold_exc).__name__}: {hold_exc}"
        self._was_enabled = False
        self._q_cmd = None
        with self._lock:
            if not self._loop_fault:
                self._loop_fault = why
            self._fault = self._loop_fault
        return self._publish_fault(now, self._fault)

    def _publish_fault(self, now: float, fault: str) -> Snapshot:
        """Publish the last state again as a new period, with motion off and ``fault`` (never raises
        for a listener: each is tried once)."""
        last = self._snapshot
        snap = replace(
            last,
            seq=self._seq,
            t_s=now - self._t_start,
            wall_s=time.time(),
            mode=(Mode.ESTOP if self._estop else Mode.FAULT).value,
            enabled=self._enabled,
            estop=self._estop,
            holder=self._lease.holder,
            status="none",
            message="",
            solve_us=0.0,
            step_us=0.0,
            fault=fault,
            fixture_binding="",
        )
        self._seq += 1
        self._snapshot = snap
        self._history.append(snap)
        for fn in self._listeners:
            with contextlib.suppress(Exception):  # a failing reader must not stop the others (the ring)
                fn(snap)
        return snap

    def _judge_deadman_locked(self, now_s: float) -> None:
        """Disable motion if the holder has been silent for longer than ``deadman_s`` (under the lock).

        Judged here, in the loop (the only writer of state), so that a hung or dead requester
        cannot keep motion alive: only its commands and heartbeats move ``ControlLease.beat_s``.
        """
        if not self._enabled or self.deadman_s is None:
            return
        silent = self._lease.silent_for(now_s)
        if silent > self.deadman_s:
            self._stop_motion_locked(
                f"deadman: no command or heartbeat from {self._lease.holder} for {silent:.2f} s "
                f"(at most {self.deadman_s:g} s while enabled)"
            )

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
        binding: str = "",
    ) -> Snapshot:
        rcm, axis = self._entry(self._hole_index)
        fixtures = self.controller.fixtures
        clear = [f.clearance_m(np.asarray(model_tip)) for f in fixtures]
        clear = [c for c in clear if math.isfinite(c)]
        periods = self._periods
        t = self._clock() if now is None else now
        progress = 0.0 if path is None else path.progress
        ref = self._ref
        snap = Snapshot(
            seq=self._seq,
            t_s=t - self._t_start,
            q=read_only(q),
            tip_m=read_only(tip),
            model_tip_m=read_only(model_tip),
            target_m=read_only(ref if target is None else target),
            reference_m=read_only(ref),
            tip_error_m=float(np.linalg.norm(np.asarray(tip) - ref)),
            rcm_m=read_only(rcm),
            entry_axis=read_only(axis),
            rcm_distance_m=self.model.rcm_distance(np.asarray(q), rcm),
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
            feedback="" if self._correction is None else self._correction.message,
            heartbeat_age_s=self._lease.silent_for(t),
            stop_reason=self._stop_reason,
            tip_outside_lesion_m=float(self.lesion.signed_distance(np.asarray(tip))[0]),
            wall_clearance_m=min(clear) if clear else 0.0,
            fixtures=",".join(self._fixture_names()),
            fixture_binding=binding,
            arm_late=self._gaps[0],
            arm_gap_max_s=self._gaps[1],
            cable_late=self._gaps[2],
            cable_gap_max_s=self._gaps[3],
        )
        self._seq += 1  # only once the snapshot is made: a failed one leaves no gap in ``seq``
        return snap

    def _fixture_names(self) -> list[str]:
        names: list[str] = []
        for f in self.controller.fixtures:
            names += list(dict.fromkeys(f.row_names()))
        return names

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
        self._t_start = self._clock()
        self._last_tick = None
        k = 0
        try:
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
        except BaseException as exc:  # not an Exception (tick catches those): the thread ends
            self._loop_died(exc)

    def _loop_died(self, exc: BaseException) -> None:
        """The loop thread ends by ``exc``: motion off, the robot held, a last state saying why."""
        why = f"the control loop thread stopped: {type(exc).__name__}: {exc}"
        with self._lock:
            self._died = why
            self._stop_motion_locked(why)
        try:
            self.robot_io.hold()
        except Exception as hold_exc:
            why += f"; hold failed: {type(hold_exc).__name__}: {hold_exc}"
        self._died = why
        self._publish_fault(self._clock(), why)
