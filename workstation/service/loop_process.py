"""The control loop in its own process, and the proxy the scene and the API talk to.

``workstation serve`` runs ``ControlService`` in a spawned child process, away from the GIL of
the scene and the API, and gives the rest of the workstation a ``ControlProcess``: the same
contract (``port.ControlPort``). Requests are synchronous calls over a pipe, served by a request
thread in the child (the same errors come back); the state comes back through shared memory
(``SnapshotRing``, one record per period); the e-stop raises a shared flag first, so it acts
even while the pipe is busy. A lost parent makes the child latch the e-stop and exit; a lost
child makes calls fail and ``snapshot()`` report mode "estop". Details: docs/control-loop.md.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from workstation.control import ControllerSettings
from workstation.core import (
    DEFAULT_ANATOMY,
    Anatomy,
    FloatArray,
    IdlePoller,
    Snapshot,
    check_cpu,
    default_loop_cpu,
    pin_to_cpu,
    set_normal,
    try_fifo,
)
from workstation.hardware import HardwareConfig, RobotIO
from workstation.kinematics import RobotModel, load_default
from workstation.service.control_service import ControlService
from workstation.service.docking import DEFAULT_INSERTION_M
from workstation.service.errors import NotHolderError, ServiceError, checked_rate
from workstation.service.port import ControlPort, request_names
from workstation.service.snapshot_ring import RING_LEN, SnapshotRing, shared_memory

#: Requests the child serves: the contract's requests (``port.ControlRequests``).
REQUESTS = request_names()
#: A snapshot older than this is reported as a stalled loop [s].
STALL_S = 0.25
_ERRORS: dict[str, type[ServiceError]] = {"NotHolderError": NotHolderError, "ServiceError": ServiceError}


class ControlProcess:
    """Runs ``ControlService`` in a child process; the same contract (``port.ControlPort``).

    Args:
        rate_hz, anatomy, hole_index, insertion_m, settings, q0: as for ``ControlService``
            (``q0`` skips the docking IK in the child when the caller knows it).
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
    ) -> None:
        self.rate_hz = checked_rate(rate_hz)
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
        }
        self.hardware = hardware
        self.fifo_priority = fifo_priority
        self.start_timeout_s = start_timeout_s
        self.call_timeout_s = call_timeout_s
        ctx = mp.get_context("spawn")
        self._buf = shared_memory(ctx, RING_LEN)  # with a lock on CPUs the seqlock is not proven on
        self._ring = SnapshotRing(self._buf)
        self._ring.reset()
        self._ctx = ctx
        self._proc: mp.process.BaseProcess | None = None
        self._conn: Connection | None = None
        self._rpc_lock = threading.Lock()
        self._holder: str | None = None
        self._dead_reason = ""
        self._ready = False
        #: Who pressed the e-stop last (None: a local caller).
        self.estop_by: str | None = None
        #: How the child's loop thread is scheduled (after ``start``).
        self.scheduling = "not started"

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
            ),
            name="control-loop",
            daemon=True,
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self._ready = False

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
        self._ready = True
        self._dead_reason = ""

    def stop(self, timeout_s: float = 3.0) -> None:
        """Stop the loop (the robot holds) and wait for the child to exit (idempotent)."""
        proc, conn = self._proc, self._conn
        if proc is None:
            return
        if conn is not None:
            try:
                with self._rpc_lock:
                    conn.send(("stop", ()))
                    if conn.poll(timeout_s):
                        conn.recv()
            except (OSError, EOFError):
                pass
        proc.join(timeout_s)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout_s)
        if conn is not None:
            conn.close()
        self._proc, self._conn = None, None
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
        snap = self._ring.latest()
        if snap is None:
            raise ServiceError("the control process has not published a state yet")
        if self._proc is not None and not self._proc.is_alive():
            self._dead_reason = f"the control process exited (code {self._proc.exitcode}): nothing is commanded"
        if self._dead_reason and (self._proc is None or not self._proc.is_alive()):
            return replace(snap, mode="estop", enabled=False, fault=self._dead_reason)
        age = time.time() - snap.wall_s
        if self._ready and age > max(STALL_S, 20 * self.period_s):
            return replace(snap, fault=f"the control loop has not published for {age:.2f} s (stalled)")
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
        with self._rpc_lock:
            conn, proc = self._conn, self._proc
            if conn is None or proc is None or not proc.is_alive():
                raise ServiceError("the control process is not running")
            try:
                conn.send((name, args))
                if not conn.poll(self.call_timeout_s):
                    raise ServiceError(f"the control process did not answer {name} within {self.call_timeout_s:g} s")
                reply = conn.recv()
            except (OSError, EOFError):
                raise ServiceError("the control process is not running") from None
            self._holder = reply[-1]
        if reply[0] == "ok":
            return reply[1]
        raise _ERRORS.get(reply[1], ServiceError)(reply[2])

    def take_control(self, client_id: str) -> None:
        self._call("take_control", client_id)

    def release_control(self, client_id: str) -> None:
        self._call("release_control", client_id)

    def client_disconnected(self, client_id: str) -> None:
        """A client went away (if it held control, motion stops); nothing to do once the child is gone."""
        if self.running:
            with contextlib.suppress(ServiceError):
                self._call("client_disconnected", client_id)

    def enable(self, client_id: str) -> None:
        self._call("enable", client_id)

    def disable(self, client_id: str) -> None:
        self._call("disable", client_id)

    def estop(self, client_id: str | None = None) -> None:
        """Stop at once and latch: the shared flag first (acts even if the call fails), then the call."""
        self._ring.request_estop()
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
) -> None:
    """The control process: build the service, publish every period into the ring, serve requests."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops us cleanly
    sys.setswitchinterval(2e-4)  # the request thread must not hold the GIL long when the loop wakes
    ring = SnapshotRing(buf)
    loop_cpu, idle_poll = cpu
    poller: IdlePoller | None = None
    try:
        if loop_cpu is not None:
            pin_to_cpu(loop_cpu, whole_process=True)  # the threads imports started, and all later ones
        if hardware is not None:
            params = {**params, "q0": None, "robot_io": _hardware_robot(hardware)}
        svc = ControlService(**params)
        if idle_poll and loop_cpu is not None:
            poller = IdlePoller(loop_cpu)  # from this (main) thread: the poller dies with it
            poller.start()
    except Exception as exc:  # refuse to start with the reason, not a traceback in another process
        if poller is not None:
            poller.stop()
        conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    ring.write(svc.snapshot())
    svc.add_listener(ring.write)
    lost = threading.Event()

    def pre_tick() -> None:
        if ring.take_estop_request():
            svc.estop(svc.estop_by)
        if not lost.is_set() and os.getppid() != parent_pid:
            lost.set()
        if lost.is_set():
            svc.estop("control link lost")

    svc.add_pre_tick(pre_tick)
    # A full garbage collection walks every object, a stall of many periods after start-up;
    # freezing the start-up heap leaves the collector only what the loop allocates since.
    gc.collect()
    gc.freeze()
    svc.start(fifo_priority)
    # This thread serves requests and so holds the GIL now and then: were it preempted by other
    # programs meanwhile, the SCHED_FIFO loop would wait for it (priority inversion). So it runs
    # just below the loop's priority, except for the heavy requests (``_HEAVY``).
    request_fifo = fifo_priority is not None and svc.scheduling.startswith("SCHED_FIFO")
    if request_fifo:
        try_fifo(max(1, (fifo_priority or 2) - 1))
    where = "" if loop_cpu is None else f", CPU {loop_cpu}" + (", idle-poll" if poller is not None else "")
    conn.send(("ready", svc.scheduling + where))
    try:
        while not lost.is_set():
            if not conn.poll(0.2):
                continue
            try:
                name, args = conn.recv()
            except EOFError:
                break
            if name == "stop":
                conn.send(("ok", None, svc.holder))
                break
            if request_fifo and name in _HEAVY:
                set_normal()
                conn.send(_serve(svc, ring, name, args))
                try_fifo(max(1, (fifo_priority or 2) - 1))
            else:
                conn.send(_serve(svc, ring, name, args))
    except (OSError, EOFError):
        pass
    finally:
        lost.set()
        svc.estop("control link lost")
        deadline = time.monotonic() + 0.5  # let the loop publish the latched state once
        seq = svc.snapshot().seq
        while svc.snapshot().seq == seq and time.monotonic() < deadline and svc.running:
            time.sleep(svc.period_s)
        svc.stop()
        svc.robot_io.close()  # hold, then release the links (servoStop + stopScript; the drive halts)
        if poller is not None:
            poller.stop()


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


#: Requests that compute or wait for milliseconds to seconds (docking IK, building a controller,
#: reconnecting a lost link on reset): served at normal priority so they cannot starve other programs.
_HEAVY = frozenset({"redock", "update_settings", "reset_estop"})


def _serve(svc: ControlService, ring: SnapshotRing, name: str, args: tuple[Any, ...]) -> tuple[Any, ...]:
    if name not in REQUESTS:
        return ("err", "ServiceError", f"unknown request {name!r}", svc.holder)
    try:
        if name == "reset_estop":
            svc.reset_estop(args[0])  # checks the lease first
            ring.clear_estop_request()  # a flag the loop has not taken yet must not re-latch after the reset
            svc.reset_estop(args[0])
        if name == "update_settings":
            value: Any = svc.update_settings(args[0], **args[1])
        elif name != "reset_estop":
            value = getattr(svc, name)(*args)
        else:
            value = None
        if name == "estop":
            ring.clear_estop_request()  # latched by the call itself
    except ServiceError as exc:
        return ("err", type(exc).__name__, str(exc), svc.holder)
    except Exception as exc:  # a bug in a request: report it, keep the loop running
        return ("err", "ServiceError", f"internal error in {name}: {type(exc).__name__}: {exc}", svc.holder)
    return ("ok", value, svc.holder)
