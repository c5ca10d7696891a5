"""The control loop in its own process, and the proxy the scene and the API talk to.

``workstation serve`` runs ``ControlService`` in a spawned child process, away from the GIL of
the scene and the API, and gives the rest of the workstation a ``ControlProcess``: the same
contract (``port.ControlPort``). Requests are synchronous calls over a pipe, served by a request
thread in the child (the same errors come back); the state comes back through shared memory
(``SnapshotRing``, one record per period); the e-stop raises a shared flag first, so it acts
even while the pipe is busy. Each call carries a request id; a late reply to a timed-out call is
dropped. The two processes watch each other: the parent beats into shared memory and the child
latches the e-stop when the beat stops (a hung parent); the parent reads the loop's age from the
ring (a hung child). A lost parent or SIGTERM/SIGHUP makes the child latch the e-stop, hold and
close the drivers and exit; a lost child makes calls fail and ``snapshot()`` report mode
"estop". Details: docs/control-loop.md.
"""

from __future__ import annotations

import contextlib
import faulthandler
import gc
import itertools
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from workstation.control import ControllerSettings, FixtureSpec, load_kernel
from workstation.core import (
    DEFAULT_ANATOMY,
    Anatomy,
    ClosedSurface,
    FloatArray,
    IdlePoller,
    Snapshot,
    anatomy_lesion,
    check_cpu,
    default_loop_cpu,
    pin_to_cpu,
    scheduled,
    set_normal,
    try_fifo,
)
from workstation.hardware import HardwareConfig, RobotIO
from workstation.kinematics import RobotModel, load_default
from workstation.kinematics.world import WorldSpec
from workstation.service.control_service import SHUTDOWN, ControlService
from workstation.service.docking import DEFAULT_INSERTION_M, docked_q
from workstation.service.errors import NotHolderError, ServiceError, checked_rate
from workstation.service.lease import not_holder
from workstation.service.port import ControlPort, request_names
from workstation.service.snapshot_ring import ESTOP_SHUTDOWN, RING_LEN, SnapshotRing, shared_memory

#: Requests the child serves: the contract's requests (``port.ControlRequests``).
REQUESTS = request_names()
#: A snapshot older than this is reported as a stalled loop [s] (and, while motion was enabled,
#: the parent raises the e-stop flag: the loop latches it the moment it runs again).
STALL_S = 0.25
#: The parent writes its heartbeat into shared memory this often [s].
HEARTBEAT_S = 0.05
#: The child latches the e-stop when the parent's heartbeat is older than this and the parent is
#: stopped (SIGSTOP, a debugger: its /proc state) [s]: caught within this plus one period.
PARENT_TIMEOUT_S = 0.35
#: ... or older than this while the parent runs (a C call holding its GIL) [s]. A shorter bound
#: e-stopped a loaded test machine whose workstation threads were only starved (beats 0.35 s late).
PARENT_BUSY_TIMEOUT_S = 2.0
#: Exit code of a control process whose loop thread stopped by itself.
EXIT_LOOP_DIED = 3
_ERRORS: dict[str, type[ServiceError]] = {"NotHolderError": NotHolderError, "ServiceError": ServiceError}


class ControlProcess:
    """Runs ``ControlService`` in a child process; the same contract (``port.ControlPort``).

    Args:
        rate_hz, anatomy, hole_index, insertion_m, settings, q0, lesion, fixtures: as for
            ``ControlService`` (``q0`` skips the docking IK in the child when the caller knows it).
        fifo_priority: SCHED_FIFO priority for the child's loop thread (None: normal priority).
        start_timeout_s: how long ``start`` waits for the child to be ready [s].
        call_timeout_s: how long a request waits for its answer [s] (re-docking to a new hole
            runs the docking IK: seconds).
        hardware: drive the real robot with these settings (``hardware.config``); the child
            builds and connects the drivers (ur_rtde's constructors block with the GIL held, so
            never in the workstation process). None: simulation.
        loop_cpu: pin the child (its loop and request threads) to this CPU (None: not pinned;
            ``ValueError`` if this process may not use it).
        idle_poll: keep the loop's CPU from idling with an ``IdlePoller`` (``loop_cpu``);
            pins to the last allowed CPU if ``loop_cpu`` is None.
        robot: builds the connected drivers in the child instead of ``hardware`` or the
            simulation (a picklable callable, e.g. a module-level function or a ``partial`` of
            one: tests and fault campaigns put drivers with injected faults under the real process).
        world: simulate this world (``kinematics.world``): the child hands it to the simulated
            drivers only (``hardware.sim.world_robot``). None: the ideal simulation.
        pivot_poses: in a world, the poses of the pivot calibration at docking (``ControlService``; 0: none).
    """

    def __init__(
        self,
        rate_hz: float = 125.0,
        anatomy: Anatomy = DEFAULT_ANATOMY,
        hole_index: int | None = None,
        insertion_m: float = DEFAULT_INSERTION_M,
        settings: ControllerSettings | None = None,
        q0: Sequence[float] | None = None,
        fifo_priority: int | None = 40,
        start_timeout_s: float = 60.0,
        call_timeout_s: float = 30.0,
        hardware: HardwareConfig | None = None,
        loop_cpu: int | None = None,
        idle_poll: bool = False,
        robot: Callable[[], RobotIO] | None = None,
        lesion: ClosedSurface | None = None,
        fixtures: FixtureSpec | None = None,
        world: WorldSpec | None = None,
        pivot_poses: int = 8,
    ) -> None:
        if world is not None and hardware is not None:
            raise ServiceError("a simulated world and the hardware exclude each other")
        self.world = world
        self.rate_hz = checked_rate(rate_hz)
        self.lesion = lesion if lesion is not None else anatomy_lesion(anatomy)
        self._fixtures = fixtures if fixtures is not None else FixtureSpec()
        if idle_poll and loop_cpu is None:
            loop_cpu = default_loop_cpu()
        self.loop_cpu = None if loop_cpu is None else check_cpu(loop_cpu)
        self.idle_poll = bool(idle_poll)
        self.period_s = 1.0 / self.rate_hz
        self.anatomy = anatomy
        self.holes = anatomy.holes()
        self.insertion_m = insertion_m
        self.model = RobotModel(load_default())
        self._settings = settings or ControllerSettings()
        self._params: dict[str, Any] = {
            "rate_hz": rate_hz,
            "anatomy": anatomy,
            "hole_index": hole_index,
            "insertion_m": insertion_m,
            "settings": self._settings,
            "q0": None if q0 is None else [float(v) for v in q0],
            "lesion": self.lesion,
            "fixtures": self._fixtures,
            "pivot_poses": pivot_poses,
        }
        self.hardware = hardware
        self.robot = robot
        self.fifo_priority = fifo_priority
        self.start_timeout_s = start_timeout_s
        self.call_timeout_s = call_timeout_s
        ctx = mp.get_context("spawn")
        self._buf = shared_memory(ctx, RING_LEN)  # with a lock on CPUs the seqlock is not proven on
        self._ring = SnapshotRing(self._buf)
        self._ring.reset()
        self._beat = ctx.RawArray("d", 1)  # the parent's heartbeat: time.monotonic() [s]
        #: The control holder's latest heartbeat [s, perf_counter: CLOCK_MONOTONIC, as the child's
        #: service clock]; written only for ``_holder``, read by the loop each period.
        self._holder_beat = ctx.RawArray("d", 1)
        self._holder_beat_lock = threading.Lock()
        self._ctx = ctx
        self._proc: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._slow_conn: Connection | None = None  # the heavy requests' own pipe (``_HEAVY``)
        self._slow_lock = threading.Lock()
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()
        self._rpc_lock = threading.Lock()
        self._request_ids = itertools.count(1)
        self._holder: str | None = None
        self._dead_reason = ""
        self._ready = False
        #: Who pressed the e-stop last (None: a local caller).
        self.estop_by: str | None = None
        #: How the child's loop thread is scheduled (after ``start``).
        self.scheduling = "not started"
        #: How the child docked, if by hand in a world: the pivot calibration ("" otherwise; after ``start``).
        self.docking = ""

    # ---------------------------------------------------------------- life cycle --------------
    def start(self) -> None:
        """Spawn the child and wait until its loop runs; raises ``ServiceError`` if it cannot start."""
        self.launch()
        self.wait_ready()

    def launch(self) -> None:
        """Spawn the child (returns at once; ``wait_ready`` waits for it). Idempotent."""
        if self._proc is not None:
            return
        parent, child = self._ctx.Pipe(duplex=True)
        slow_parent, slow_child = self._ctx.Pipe(duplex=True)
        self._beat[0] = time.monotonic()
        proc = self._ctx.Process(
            target=_child_main,
            args=(
                child,
                self._buf,
                self._params,
                self.fifo_priority,
                os.getpid(),
                self.hardware,
                (self.loop_cpu, self.idle_poll),
                self._beat,
                self.robot,
                slow_child,
                self.world,
                self._holder_beat,
            ),
            name="control-loop",
            daemon=True,
        )
        proc.start()
        child.close()
        slow_child.close()
        self._proc, self._conn, self._slow_conn = proc, parent, slow_parent
        self._ready = False
        self._watchdog_stop.clear()
        self._watchdog = threading.Thread(target=self._watch, name="control-watchdog", daemon=True)
        self._watchdog.start()

    def _watch(self) -> None:
        """The parent's side of the watchdog: beat every ``HEARTBEAT_S``; a loop that has not
        published for ``stall_s`` while motion was enabled gets the e-stop flag."""
        try_fifo(None if self.fifo_priority is None else 1)  # a busy workstation must not delay the beat
        while True:
            self._beat[0] = time.monotonic()
            now = time.time()  # before the read (see ``snapshot``)
            snap = self._ring.latest() if self._ready else None
            if snap is not None and snap.enabled and not snap.estop and now - snap.wall_s > self.stall_s:
                self._ring.request_estop()  # the hung loop latches it before it commands anything again
            if self._watchdog_stop.wait(HEARTBEAT_S):
                return

    @property
    def stall_s(self) -> float:
        """A loop that has not published for this long is stalled [s] (``STALL_S``, or 20 periods)."""
        return max(STALL_S, 20 * self.period_s)

    def wait_ready(self) -> None:
        """Wait until the launched child's loop runs (docking: seconds); ``ServiceError`` if it fails."""
        proc, parent = self._proc, self._conn
        if proc is None or parent is None:
            raise ServiceError("the control process was not launched")
        if self._ready:
            return
        if not parent.poll(self.start_timeout_s):
            self.stop()
            raise ServiceError(f"the control process did not start within {self.start_timeout_s:g} s")
        try:
            msg = parent.recv()
        except EOFError:
            self.stop()
            raise ServiceError(f"the control process exited at start (code {proc.exitcode})") from None
        if msg[0] != "ready":
            self.stop()
            raise ServiceError(f"the control process could not start: {msg[1]}")
        self.scheduling = msg[1]
        self.docking = msg[2]
        self._ready = True
        self._dead_reason = ""

    def stop(self, timeout_s: float = 3.0) -> None:
        """Stop the loop (the robot holds) and wait for the child to exit (idempotent)."""
        proc, conn = self._proc, self._conn
        if proc is None:
            return
        if not self._ready:  # still starting (docking, connecting): it serves no pipe yet
            proc.terminate()
        elif conn is not None:
            try:
                with self._rpc_lock:
                    rid = next(self._request_ids)
                    conn.send((rid, "stop", ()))
                    deadline = time.monotonic() + timeout_s
                    while conn.poll(max(0.0, deadline - time.monotonic())):
                        if conn.recv()[0] == rid:  # the stop's reply (late replies to earlier calls dropped)
                            break
            except (OSError, EOFError):
                pass
        proc.join(timeout_s)
        if proc.is_alive():
            proc.terminate()  # SIGTERM: the child holds and closes its drivers
            proc.join(timeout_s)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout_s)
        self._watchdog_stop.set()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
            self._watchdog = None
        for c in (conn, self._slow_conn):
            if c is not None:
                c.close()
        self._proc, self._conn, self._slow_conn = None, None, None
        self._dead_reason = "the control process was stopped"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        """The child's process id (None before ``start``)."""
        return None if self._proc is None else self._proc.pid

    # ---------------------------------------------------------------- reading -----------------
    def snapshot(self) -> Snapshot:
        """The latest state the loop published (never blocks). If the child died, the last state
        with mode "estop" and the reason in ``fault``."""
        now = time.time()  # before the read: a reader preempted after it must not see a stall
        snap = self._ring.latest()
        if snap is None:
            raise ServiceError("the control process has not published a state yet")
        if self._proc is not None and not self._proc.is_alive():
            self._dead_reason = f"the control process exited (code {self._proc.exitcode}): nothing is commanded"
        if self._dead_reason and (self._proc is None or not self._proc.is_alive()):
            why = f"{self._dead_reason}; {snap.fault}" if snap.fault else self._dead_reason
            return replace(snap, mode="estop", enabled=False, fault=why)
        age = now - snap.wall_s
        if self._ready and age > self.stall_s:
            why = f"the control loop has not published for {age:.2f} s (stalled)"
            return replace(snap, mode="fault", enabled=False, fault=why)
        return snap

    def snapshots_since(self, seq: int) -> list[Snapshot]:
        """Every published snapshot newer than ``seq`` still in the ring (8 s), oldest first."""
        return self._ring.since(seq)

    def columns_since(self, seq: int, names: Sequence[str]) -> dict[str, np.ndarray]:
        """A few fields of every period newer than ``seq`` as arrays (``SnapshotRing.columns_since``)."""
        return self._ring.columns_since(seq, names)

    @property
    def holder(self) -> str | None:
        """Who holds the control lease (exact: only requests through this proxy change it)."""
        return self._holder

    @property
    def settings(self) -> ControllerSettings:
        return self._settings

    # ---------------------------------------------------------------- requests ----------------
    def _call(self, name: str, *args: Any) -> Any:
        """Send request ``name`` with a new id and wait for the reply with that id; replies to
        earlier calls that timed out arrive late and are dropped. The heavy requests (``_HEAVY``:
        a reset that reconnects, re-docking) have their own pipe, so the others are answered meanwhile."""
        heavy = name in _HEAVY
        with self._slow_lock if heavy else self._rpc_lock:
            conn, proc = (self._slow_conn if heavy else self._conn), self._proc
            if conn is None or proc is None or not proc.is_alive():
                raise ServiceError("the control process is not running")
            rid = next(self._request_ids)
            deadline = time.monotonic() + self.call_timeout_s
            try:
                conn.send((rid, name, args))
                while True:
                    if not conn.poll(max(0.0, deadline - time.monotonic())):
                        raise ServiceError(
                            f"the control process did not answer {name} within {self.call_timeout_s:g} s"
                        )
                    reply = conn.recv()
                    if reply[0] == rid:
                        break
            except (OSError, EOFError):
                raise ServiceError("the control process is not running") from None
            self._holder = reply[-1]
        if reply[1] == "ok":
            return reply[2]
        raise _ERRORS.get(reply[2], ServiceError)(reply[3])

    def take_control(self, client_id: str) -> None:
        self._call("take_control", client_id)

    def release_control(self, client_id: str) -> None:
        self._call("release_control", client_id)

    def client_disconnected(self, client_id: str) -> None:
        """A client went away (if it held control, motion stops); nothing to do once the child is gone."""
        if self.running:
            with contextlib.suppress(ServiceError):
                self._call("client_disconnected", client_id)

    def heartbeat(self, client_id: str) -> None:
        """The holder's heartbeat, past the pipe: its time goes into shared memory, which the loop
        reads each period (a pipe call can wait behind other requests; the deadman must not).
        ``NotHolderError`` for anyone but the holder (``_holder`` is exact: every reply carries it,
        and the lease changes hands only through this proxy)."""
        t = time.perf_counter()
        if not self.running:
            raise ServiceError("the control process is not running")
        holder = self._holder
        if client_id != holder:
            raise not_holder(client_id, holder)
        with self._holder_beat_lock:
            self._holder_beat[0] = max(self._holder_beat[0], t)

    def enable(self, client_id: str) -> None:
        self._call("enable", client_id)

    def disable(self, client_id: str, reason: str = "") -> None:
        self._call("disable", client_id, reason)

    def estop(self, client_id: str | None = None) -> None:
        """Stop at once and latch: the shared flag first (acts even if the call fails), then the call."""
        self._ring.request_estop(shutdown=client_id == SHUTDOWN)
        self.estop_by = client_id
        with contextlib.suppress(ServiceError):  # the flag is up; a dead child commands nothing anyway
            self._call("estop", client_id)

    def reset_estop(self, client_id: str) -> None:
        self._call("reset_estop", client_id)

    def set_target(self, client_id: str, target_m: Sequence[float] | FloatArray) -> None:
        self._call("set_target", client_id, [float(v) for v in np.asarray(target_m, dtype=float).ravel()])

    def run_path(
        self,
        client_id: str,
        points_m: FloatArray | Sequence[Sequence[float]],
        speed_m_s: float | None = None,
        closed: bool = False,
    ) -> int:
        pts = np.asarray(points_m, dtype=float).tolist()
        return int(self._call("run_path", client_id, pts, speed_m_s, closed))

    def stop_path(self, client_id: str) -> None:
        self._call("stop_path", client_id)

    def redock(self, client_id: str, hole_index: int) -> None:
        self._call("redock", client_id, hole_index)

    @property
    def fixtures(self) -> FixtureSpec:
        return self._fixtures

    def set_fixtures(self, client_id: str, spec: FixtureSpec) -> FixtureSpec:
        new: FixtureSpec = self._call("set_fixtures", client_id, spec)
        self._fixtures = new
        return new

    def update_settings(self, client_id: str, **changes: float | int) -> ControllerSettings:
        new: ControllerSettings = self._call("update_settings", client_id, changes)
        self._settings = new
        return new

    def path_outcome(self, path_id: int) -> tuple[str, float] | None:
        out = self._call("path_outcome", path_id)
        return None if out is None else (str(out[0]), float(out[1]))


def _both_keep_the_contract(thread: ControlService, process: ControlProcess) -> tuple[ControlPort, ControlPort]:
    """Never called: mypy checks that both forms of the loop satisfy ``ControlPort``."""
    return thread, process


def _child_main(
    conn: Connection,
    buf: Any,
    params: dict[str, Any],
    fifo_priority: int | None,
    parent_pid: int,
    hardware: HardwareConfig | None = None,
    cpu: tuple[int | None, bool] = (None, False),
    beat: Any = None,
    robot: Callable[[], RobotIO] | None = None,
    slow_conn: Connection | None = None,
    world: WorldSpec | None = None,
    holder_beat: Any = None,
) -> None:
    """The control process: build the service, publish every period into the ring, serve requests
    (the heavy ones, ``_HEAVY``, on their own pipe and thread: a reset that reconnects takes seconds).

    Ends (e-stop latched, drivers held and closed, exit 0) on the parent's "stop", a lost parent,
    SIGTERM or SIGHUP; exits ``EXIT_LOOP_DIED`` if the loop thread stopped by itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops us cleanly
    faulthandler.enable(all_threads=True)  # a crash in a C extension prints every thread's stack
    stop_signals: list[str] = []
    starting = [True]

    def on_stop_signal(signum: int, frame: object) -> None:
        stop_signals.append(signal.Signals(signum).name)
        if starting[0]:  # docking or connecting: end it now (nothing is commanded yet)
            starting[0] = False
            raise _StartStopped(stop_signals[0])
        # else only a note (this thread may hold the service's lock): the loop latches the e-stop

    signal.signal(signal.SIGTERM, on_stop_signal)
    signal.signal(signal.SIGHUP, on_stop_signal)
    sys.setswitchinterval(2e-4)  # the request thread must not hold the GIL long when the loop wakes
    ring = SnapshotRing(buf)
    loop_cpu, idle_poll = cpu
    poller: IdlePoller | None = None
    robot_io: RobotIO | None = None
    try:
        if loop_cpu is not None:
            pin_to_cpu(loop_cpu, whole_process=True)  # the threads imports started, and all later ones
        if (kernel := load_kernel()) is not None:
            # Loading the compiled step holds the GIL for up to a second: before the links start,
            # or the drive's heartbeat thread would starve (the drive quick-stops after 250 ms).
            kernel.warm_up()
        # A full garbage collection walks every object (~0.1 s, the GIL held): now, before the links
        # start; the heap is frozen once the service is built, so later collections see only what
        # the loop allocates since.
        gc.collect()
        # The drivers' threads (CAN notifier, sender, supervisor, heartbeat; ur_rtde's) inherit
        # SCHED_FIFO just below the loop's: at normal priority, a thread preempted by other
        # programs while it holds the GIL stalls the loop, and a starved heartbeat stops the drive.
        with scheduled(os.SCHED_FIFO, _driver_fifo(fifo_priority)):
            if robot is not None:
                robot_io = robot()
            elif hardware is not None:
                robot_io = _hardware_robot(hardware)
            elif world is not None:
                robot_io = _world_robot(world, params)
        if robot_io is not None:
            params = {**params, "q0": None, "robot_io": robot_io}
        svc = ControlService(**params)
        if idle_poll and loop_cpu is not None:
            poller = IdlePoller(loop_cpu)  # from this (main) thread: the poller dies with it
            poller.start()
        starting[0] = False
    except (Exception, _StartStopped) as exc:  # refuse to start with the reason, not a traceback elsewhere
        starting[0] = False
        if poller is not None:
            poller.stop()
        if robot_io is not None:
            with contextlib.suppress(Exception):
                robot_io.close()
        if not isinstance(exc, _StartStopped):
            conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    ring.write(svc.snapshot())
    svc.add_listener(ring.write)
    svc.add_estop_source(lambda: SHUTDOWN if (flag := ring.take_estop_request()) == ESTOP_SHUTDOWN else bool(flag))
    lost = threading.Event()

    def pre_tick() -> None:
        if not lost.is_set() and os.getppid() != parent_pid:
            lost.set()
        if lost.is_set():
            svc.estop("control link lost")
        elif stop_signals:
            svc.estop(f"{stop_signals[0]}: shutting down")
        elif beat is not None and _parent_hung(time.monotonic() - beat[0], parent_pid):
            svc.estop(f"watchdog: no heartbeat from the workstation process for {time.monotonic() - beat[0]:.2f} s")

    svc.add_pre_tick(pre_tick)
    if holder_beat is not None:
        svc.add_beat_source(lambda: holder_beat[0])
    gc.freeze()
    svc.start(fifo_priority)
    # This thread serves requests and so holds the GIL now and then: were it preempted by other
    # programs meanwhile, the SCHED_FIFO loop would wait for it (priority inversion). So it runs
    # just below the loop's priority, except for the heavy requests (``_HEAVY``).
    request_fifo = fifo_priority is not None and svc.scheduling.startswith("SCHED_FIFO")
    if request_fifo:
        try_fifo(max(1, (fifo_priority or 2) - 1))
    if slow_conn is not None:
        threading.Thread(
            target=_serve_heavy, args=(svc, ring, slow_conn, _driver_fifo(fifo_priority)), name="heavy-requests",
            daemon=True,
        ).start()  # fmt: skip
    where = "" if loop_cpu is None else f", CPU {loop_cpu}" + (", idle-poll" if poller is not None else "")
    exit_code = 0
    try:
        if not stop_signals:
            conn.send(("ready", svc.scheduling + where, _docking_note(svc)))
        while not lost.is_set() and not stop_signals:
            if not svc.running:  # the loop thread stopped by itself (its last state says why)
                exit_code = EXIT_LOOP_DIED
                break
            if not conn.poll(0.2):
                continue
            try:
                rid, name, args = conn.recv()
            except EOFError:
                break
            if name == "stop":
                conn.send((rid, "ok", None, svc.holder))
                break
            if request_fifo and name in _HEAVY:  # only without the heavy pipe (it serves them)
                set_normal()
                conn.send((rid, *_serve(svc, ring, name, args)))
                try_fifo(max(1, (fifo_priority or 2) - 1))
            else:
                conn.send((rid, *_serve(svc, ring, name, args)))
    except (OSError, EOFError):
        pass
    finally:
        lost.set()
        svc.estop(f"{stop_signals[0]}: shutting down" if stop_signals else "control link lost")
        deadline = time.monotonic() + 0.5  # let the loop publish the latched state once
        seq = svc.snapshot().seq
        while svc.snapshot().seq == seq and time.monotonic() < deadline and svc.running:
            time.sleep(svc.period_s)
        svc.stop()
        with contextlib.suppress(Exception):  # a failing driver must not keep the poller alive
            svc.robot_io.close()  # hold, then release the links (servoStop + stopScript; the drive halts)
        if poller is not None:
            poller.stop()
    if exit_code:
        sys.exit(exit_code)


def _docking_note(svc: ControlService) -> str:
    """The pivot calibration made at docking, in a few words ("" if none)."""
    fit = svc.pivot
    if fit is None:
        return ""
    return (
        f"pivot-calibrated at docking: {fit.poses} poses, residual {fit.residual_rms_m * 1e3:.2f} mm rms "
        f"({fit.residual_max_m * 1e3:.2f} max)"
    )


def _driver_fifo(fifo_priority: int | None) -> int | None:
    """The SCHED_FIFO priority of the drivers' threads: two below the loop's (None: normal)."""
    return None if fifo_priority is None else max(1, fifo_priority - 2)


def _serve_heavy(svc: ControlService, ring: SnapshotRing, conn: Connection, driver_fifo: int | None) -> None:
    """Serve the heavy requests' pipe until it closes: re-docking and settings at normal priority
    (they compute), a reset at the drivers' priority (it restarts their threads, which inherit it)."""
    set_normal()  # started by the request thread: not its priority
    while True:
        try:
            rid, name, args = conn.recv()
        except (OSError, EOFError):
            return
        with scheduled(os.SCHED_FIFO, driver_fifo if name == "reset_estop" else None):
            reply = (rid, *_serve(svc, ring, name, args))
        try:
            conn.send(reply)
        except OSError:
            return


def _parent_hung(age_s: float, pid: int) -> bool:
    """The parent's heartbeat, ``age_s`` old, says it hangs: ``PARENT_TIMEOUT_S`` if it is stopped,
    ``PARENT_BUSY_TIMEOUT_S`` if it runs (/proc is read only once the first is exceeded)."""
    return age_s > PARENT_TIMEOUT_S and (age_s > PARENT_BUSY_TIMEOUT_S or _process_stopped(pid))


def _process_stopped(pid: int) -> bool:
    """``pid`` is stopped (SIGSTOP) or stopped by a tracer: /proc state T or t (True where /proc cannot say)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b") ", 1)[1][:1] in (b"T", b"t")
    except (OSError, IndexError):
        return True


class _StartStopped(BaseException):
    """SIGTERM/SIGHUP while the control process starts (a ``BaseException``: start-up code must not catch it)."""


def _hardware_robot(cfg: HardwareConfig) -> RobotIO:
    """The UR5 over ur_rtde and the cable over CANopen, connected (a failed link shows as FAULT)."""
    from workstation.hardware import CanopenCable, UrRtdeArm

    robot = RobotIO(
        UrRtdeArm(cfg.arm),
        CanopenCable(cfg.cable),
        RobotModel(load_default()),
        q_tolerance_rad=cfg.arm.q_tolerance_rad,
        kind="hardware",
    )
    robot.connect()
    return robot


def _world_robot(spec: WorldSpec, params: dict[str, Any]) -> RobotIO:
    """The simulated robot in a world, docked (by hand) into the start hole; the world goes to the drivers only."""
    from workstation.hardware.sim import world_robot

    anatomy: Anatomy = params["anatomy"]
    idx = anatomy.lesion_hole if params["hole_index"] is None else params["hole_index"]
    q_nominal = docked_q(idx, params["insertion_m"], anatomy)
    robot, _ = world_robot(spec, np.asarray(anatomy.cup_center_m), q_nominal, RobotModel(load_default()))
    return robot


#: Requests that compute or wait for milliseconds to seconds (docking IK, building a controller,
#: reconnecting a lost link on reset): served at normal priority so they cannot starve other programs.
_HEAVY = frozenset({"redock", "update_settings", "reset_estop", "set_fixtures"})


def _serve(svc: ControlService, ring: SnapshotRing, name: str, args: tuple[Any, ...]) -> tuple[Any, ...]:
    if name not in REQUESTS:
        return ("err", "ServiceError", f"unknown request {name!r}", svc.holder)
    try:
        if name == "update_settings":
            value: Any = svc.update_settings(args[0], **args[1])
        else:  # reset_estop among them: once, and a flag raised meanwhile stays (the generation check)
            value = getattr(svc, name)(*args)
        if name == "estop":
            ring.clear_estop_request()  # latched by the call itself
    except ServiceError as exc:
        return ("err", type(exc).__name__, str(exc), svc.holder)
    except Exception as exc:  # a bug in a request: report it, keep the loop running
        return ("err", "ServiceError", f"internal error in {name}: {type(exc).__name__}: {exc}", svc.holder)
    return ("ok", value, svc.holder)
