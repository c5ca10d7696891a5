"""``workstation serve``: the control service, the viser scene and the REST API, until Ctrl-C.

Starts the control loop in its own process (``loop_process.ControlProcess``, rate ``--rate``,
SCHED_FIFO when the OS allows), viser on an internal loopback port behind the scene's front server
on ``--host:--port`` (``scene.SceneAccess``: the page needs the token to control, foreign Origins
get 403), the scene update thread and the API (uvicorn on a thread, ``--api-host:--api-port``);
one token for both (``workstation.api.auth``). Prints the URLs, the page's with the token only to
a terminal. SIGINT, SIGTERM and SIGHUP (Ctrl-C, ``kill``,
``systemctl stop``, ``docker stop``, a closed terminal) all do the same, during start-up too:
the e-stop first, then the threads, the control process (the drivers held and closed) and the
servers, exit 0.
"""

from __future__ import annotations

import contextlib
import gc
import os
import secrets
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any

from workstation.api import ApiServer
from workstation.control import FixtureSpec
from workstation.core import ClosedSurface, other_cpus, scheduled, threads_off_cpu
from workstation.hardware import ConfigError, HardwareConfig, load_hardware_config
from workstation.headless import SEED_SCENARIO, ScenarioError, load_scenario, load_world
from workstation.kinematics.world import WorldSpec
from workstation.recording import RecordingManager, default_recordings_dir
from workstation.scene import SCENE_HZ
from workstation.service import SHUTDOWN, ControlProcess, CoverageTracker, ServiceError


@dataclass
class Workstation:
    """A running workstation: service + viser server + scene viewer."""

    service: ControlProcess
    server: object
    viewer: object
    access: object = None
    token: str = ""
    host: str = "127.0.0.1"
    api: ApiServer | None = None
    recordings: RecordingManager | None = None
    #: How the scene, API and recording threads are scheduled ("SCHED_RR 1", "normal", or why not).
    server_scheduling: str = "normal"
    #: The reach plan's scene view (``serve --plan``), or None.
    plan_view: object | None = None
    #: The lesion's coverage (``service.CoverageTracker``), shared by the scene and the API.
    coverage: CoverageTracker | None = None

    @property
    def port(self) -> int:
        """The page's (public) port."""
        return int(self.access.port)  # type: ignore[attr-defined]

    @property
    def url(self) -> str:
        """The page's address, without the token."""
        host = "127.0.0.1" if self.host in ("", "0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}/"

    @property
    def control_url(self) -> str:
        """The page's address with the token: a browser opening it may take control."""
        return f"{self.url}?token={self.token}"

    def close(self) -> None:
        """Latch the e-stop (motion stops before anything slower), finish a running recording's
        files, then stop the API, the scene thread, the control loop and the servers; every step
        runs even if one before it fails (idempotent)."""
        steps = [lambda: self.service.estop(SHUTDOWN)]
        steps += [self.recordings.close] if self.recordings is not None else []
        steps += [self.api.stop] if self.api is not None else []
        steps += [self.plan_view.stop] if self.plan_view is not None else []  # type: ignore[attr-defined]
        steps += [self.viewer.stop, self.access.stop]  # type: ignore[attr-defined]
        steps += [self.coverage.stop] if self.coverage is not None else []
        steps += [self.service.stop, self.server.stop]  # type: ignore[attr-defined]
        errors = []
        for step in steps:
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - the rest must still stop; raised below
                errors.append(exc)
        if errors:
            raise errors[0]


#: Nice value ``serve`` asks for (below 0: ahead of ordinary programs, e.g. a browser's renderer
#: on the same machine, so the scene and the API keep their rates; the loop is SCHED_FIFO anyway).
SERVE_NICE = -10


def raise_priority(nice: int = SERVE_NICE) -> str:
    """Ask for ``nice`` for this thread and the threads it starts later (Linux nice is per thread,
    inherited at creation): call before starting the servers. Returns what happened."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except (OSError, AttributeError) as exc:
        return f"nice 0 ({exc.__class__.__name__}: {exc})"
    return f"nice {nice}"


#: SCHED_RR priority ``serve`` asks for the scene, API and recording threads: above every
#: ordinary program (two software-rendered browsers on the same 2 CPUs starve a nice −10 scene
#: thread to ~20 frames/s; at SCHED_RR 1 it holds 30), far below the control loop (SCHED_FIFO 40)
#: and its request thread (39). These threads use ~10 % of one CPU; the kernel keeps 5 % of every
#: CPU for ordinary programs whatever real-time threads do.
SERVER_RT_PRIORITY = 1


def start_workstation(
    host: str = "127.0.0.1",
    port: int = 8080,
    rate_hz: float = 125.0,
    scene_hz: float = SCENE_HZ,
    api_host: str = "127.0.0.1",
    api_port: int | None = None,
    token: str | None = None,
    lease_timeout_s: float = 5.0,
    fifo_priority: int | None = 40,
    hardware: HardwareConfig | None = None,
    recordings_dir: str | None = None,
    loop_cpu: int | None = None,
    idle_poll: bool = False,
    server_rt_priority: int | None = None,
    allow_origins: Sequence[str] = (),
    lesion: ClosedSurface | None = None,
    fixtures: FixtureSpec | None = None,
    world: WorldSpec | None = None,
    plan: dict[str, Any] | None = None,
    pelvis: ClosedSurface | None = None,
    pivot_poses: int = 8,
) -> Workstation:
    """Dock, start the loop, open the viser server behind the scene's front on ``host:port``, the
    scene, and the API if ``api_port`` is given; returns when all run. ``token`` is the page's and
    the API's (None: a new random one, ``Workstation.token``); ``allow_origins``: more origins the
    page's websockets may come from (``--allow-origin``). ``fifo_priority``: SCHED_FIFO
    priority asked for the loop (None: normal scheduling). ``hardware``: drive the real robot
    (or the peers) with these settings instead of the simulation. Recordings (GUI and API) go to
    ``recordings_dir`` (default ``recording.manager.default_recordings_dir()``). ``loop_cpu``,
    ``idle_poll``: pin the control process to a CPU and keep it from idling (``ControlProcess``).
    The scene, API and recording threads keep off the loop's CPU when it is pinned (``threads_off_cpu``).
    ``server_rt_priority``: run the scene, API and recording threads at this SCHED_RR priority
    (``core.realtime.scheduled``; the control process is launched first, so it does not inherit it);
    ``Workstation.server_scheduling`` says what the OS allowed. ``lesion``, ``fixtures``: the lesion
    wall (default the anatomy's ellipsoid) and the fixtures on at the start (``--anatomy``); ``pelvis``:
    the bone drawn translucent in the scene (None: none). ``world``: simulate a world with the
    errors of a physical system (``kinematics.world``; the simulated drivers get it), docked with a
    pivot calibration of ``pivot_poses`` poses (0: none). ``plan``: a
    reach plan (``studies.load_plan``) to show in the scene and at ``GET /api/v1/plan``."""
    import viser

    from workstation.scene import SceneAccess, SceneViewer

    service = ControlProcess(
        rate_hz=rate_hz,
        fifo_priority=fifo_priority,
        hardware=hardware,
        loop_cpu=loop_cpu,
        idle_poll=idle_poll,
        lesion=lesion,
        fixtures=fixtures,
        world=world,
        pivot_poses=pivot_poses,
    )
    token = token or secrets.token_urlsafe(32)
    service.launch()  # the child docks while this process opens the scene server
    undo: list[Callable[[], None]] = [service.stop]  # what to close if start-up fails or is stopped
    sched: list[str] = []
    try:
        with scheduled(os.SCHED_RR, server_rt_priority, sched), threads_off_cpu(service.loop_cpu):
            # viser only on loopback, behind the front on the public port
            server = viser.ViserServer(host="127.0.0.1", port=0, label="SDM workstation", verbose=False)
            undo.append(server.stop)
            access = SceneAccess(server, service, token, host, port, allow_origins)
            access.start()
            undo.append(access.stop)
            service.wait_ready()
            coverage = CoverageTracker(service)  # the lesion's coverage, swept off the loop from its snapshots
            coverage.start()
            undo.append(coverage.stop)
            # Recording: reads the service through snapshot()/snapshots_since() only; records the scene too.
            recordings = RecordingManager(
                service, recordings_dir or default_recordings_dir(), scene_server=server, coverage=coverage
            )
            undo.append(recordings.close)
            lesion_path = load_scenario(SEED_SCENARIO).lesion_path()
            viewer = SceneViewer(
                server,
                service,
                scene_hz=scene_hz,
                recordings=recordings,
                lesion_path=lesion_path,
                access=access,
                pelvis=pelvis,
                coverage=coverage,
            )
            viewer.start()
            undo.append(viewer.stop)
            ws = Workstation(
                service,
                server,
                viewer,
                access=access,
                token=token,
                host=host,
                recordings=recordings,
                server_scheduling=", ".join(sched) or "normal",
                coverage=coverage,
            )
            if plan is not None:
                from workstation.scene.plan_view import PlanView

                ws.plan_view = PlanView(server, service, plan)
                ws.plan_view.start()
                undo.append(ws.plan_view.stop)
            gc.collect()
            gc.freeze()  # the start-up heap out of later full collections (~20 ms stalls of the scene and API)
            if api_port is not None:
                from workstation.api import create_app

                app = create_app(
                    service,
                    token,
                    lease_timeout_s=lease_timeout_s,
                    scene_port=ws.port,
                    recordings=recordings,
                    coverage_tracker=coverage,
                )
                app.state.plan = plan
                api = ApiServer(app, api_host, api_port)
                api.start()
                ws.api = api
        return ws
    except BaseException:  # a failure or a stop signal (``_Stopped``) during start-up: close what runs
        for close in reversed(undo):
            with contextlib.suppress(Exception):
                close()
        raise


class _Stopped(BaseException):
    """A stop signal arrived during start-up (raised by the handler to end the wait at once; a
    ``BaseException`` like ``KeyboardInterrupt``, so start-up code does not swallow it)."""


#: The signals that stop ``serve`` (each like Ctrl-C).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _on_stop_signals(done: threading.Event, starting: threading.Event) -> None:
    """Handle ``STOP_SIGNALS``: set ``done`` (and raise ``_Stopped`` while ``starting`` is set; once)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        first = not done.is_set()
        done.set()
        if first and starting.is_set():
            raise _Stopped(signal.Signals(signum).name)

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)


def _say(text: str) -> None:
    """Print a status line; a closed terminal (SIGHUP) must not stop the shutdown."""
    with contextlib.suppress(OSError, ValueError):
        print(text, flush=True)


def idle_poll_cost(poll: bool, loop_cpu: int | None) -> str:
    """The ready line's word on the idle poller: what it costs when it runs (nothing otherwise)."""
    if not poll:
        return ""
    return f" (the idle poller keeps CPU {loop_cpu} 100 % busy: one CPU's time and power; --idle-poll off lets it idle)"


def _keep_off_hint(loop_cpu: int | None) -> str:
    """The ready line's advice for a browser on this machine: the CPUs other than the loop's."""
    others = other_cpus(loop_cpu) if loop_cpu is not None else []
    if not others:
        return ""
    return f" (a browser on this machine: taskset -c {','.join(map(str, others))} chromium …)"


def main_serve(
    host: str,
    port: int,
    rate_hz: float,
    api_host: str = "127.0.0.1",
    api_port: int | None = 8000,
    lease_timeout_s: float = 5.0,
    hardware_config: str | None = None,
    loop_cpu: int | None = None,
    idle_poll: str = "auto",
    allow_origins: Sequence[str] = (),
    anatomy_file: str | None = None,
    world: str | None = None,
    plan_dir: str | None = None,
    pivot_poses: int = 8,
) -> int:
    """CLI entry: run until SIGINT, SIGTERM or SIGHUP; exit 0 after a clean shutdown (``api_port`` None: no API).

    The token (the page's and the API's) is printed only to a terminal, as part of the page's
    address; otherwise the output says where to find it (logs never hold it). ``world``: a world
    file or preset name (``serve --world``), ``pivot_poses`` its docking's pivot calibration
    (``--pivot-poses``); ``plan_dir``: a reach study's output folder to show
    (``serve --plan``)."""
    from workstation.api import TokenError, load_or_create_token
    from workstation.core import check_cpu, resolve_idle_poll
    from workstation.scene.front import normalize_origin

    t0 = time.perf_counter()
    for origin in allow_origins:
        try:
            normalize_origin(origin)
        except ValueError as exc:
            print(f"error: --allow-origin: {exc}", file=sys.stderr)
            return 2
    try:
        poll = resolve_idle_poll(idle_poll, rate_hz)
    except ValueError as exc:
        print(f"error: --idle-poll: {exc}", file=sys.stderr)
        return 2
    if loop_cpu is not None:
        try:
            check_cpu(loop_cpu)
        except ValueError as exc:
            print(f"error: --loop-cpu: {exc}", file=sys.stderr)
            return 2
    if not (pivot_poses == 0 or 3 <= pivot_poses <= 24):
        print(f"error: --pivot-poses must be 0 (none) or 3..24, got {pivot_poses}", file=sys.stderr)
        return 2
    world_spec = None
    if world is not None:
        if hardware_config is not None:
            print("error: --world simulates the robot: it cannot be combined with --hardware", file=sys.stderr)
            return 2
        try:
            world_spec = load_world(world)
        except ScenarioError as exc:
            print(f"error: --world: {exc}", file=sys.stderr)
            return 2
    hardware = None
    if hardware_config is not None:
        try:
            hardware = load_hardware_config(hardware_config, rate_hz)
        except ConfigError as exc:
            print(f"error: hardware config {exc}", file=sys.stderr)
            return 2
    plan = None
    if plan_dir is not None:
        from workstation.studies import PlanError, load_plan

        try:
            plan = load_plan(plan_dir)
        except PlanError as exc:
            print(f"error: --plan: {exc}", file=sys.stderr)
            return 2
    anatomy: dict[str, Any] = {"lesion": None, "fixtures": None}
    if anatomy_file is not None:
        from workstation.headless.anatomy_files import AnatomyFileError, load_anatomy

        try:
            anatomy = load_anatomy(anatomy_file)
        except AnatomyFileError as exc:
            print(f"error: --anatomy: {exc}", file=sys.stderr)
            return 2
    try:
        src = load_or_create_token()
    except (TokenError, OSError) as exc:
        print(f"error: token: {exc}", file=sys.stderr)
        return 2
    where = "$WORKSTATION_TOKEN" if src.origin == "env" else str(src.path)
    if src.created:
        print(f"token: a new one, stored in {src.path} (user-only, mode 0600)", flush=True)
    else:
        print(f"token: from {where}", flush=True)
    priority = raise_priority()
    done, starting = threading.Event(), threading.Event()
    _on_stop_signals(done, starting)
    starting.set()
    ws: Workstation | None = None
    try:
        ws = start_workstation(
            host,
            port,
            rate_hz,
            api_host=api_host,
            api_port=api_port,
            token=src.token,
            lease_timeout_s=lease_timeout_s,
            hardware=hardware,
            loop_cpu=loop_cpu,
            idle_poll=poll,
            server_rt_priority=SERVER_RT_PRIORITY,
            allow_origins=allow_origins,
            lesion=anatomy["lesion"],
            fixtures=anatomy["fixtures"],
            world=world_spec,
            pivot_poses=pivot_poses,
            plan=plan,
            pelvis=anatomy.get("pelvis"),
        )
        starting.clear()
    except _Stopped:  # start_workstation closed what it had started (or it had just returned)
        starting.clear()
        if ws is not None:
            ws.close()
        _say("stopped.")
        return 0
    except OSError as exc:
        where = f"{host}:{port}" if api_port is None else f"{host}:{port} / {api_host}:{api_port}"
        print(f"error: cannot serve on {where}: {exc}", file=sys.stderr)
        return 2
    except ServiceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # The token only to a terminal (as Jupyter does); a log or a pipe gets where it is instead.
    page = ws.control_url if sys.stdout.isatty() else f"{ws.url}?token=<token> (the token is in {where})"
    print(
        f"SDM workstation ready in {time.perf_counter() - t0:.1f} s: open {page} "
        f"({'HARDWARE: ' + hardware.arm.host if hardware else 'simulated robot'}"
        f"{f' in the world {world_spec.name!r}' if world_spec else ''}"
        f"{f', {ws.service.docking}' if ws.service.docking else ''}; "
        f"control loop {rate_hz:g} Hz in its own process, {ws.service.scheduling}"
        f"{idle_poll_cost(poll, ws.service.loop_cpu)}"
        f"{_keep_off_hint(ws.service.loop_cpu)}; "
        f"scene and API {ws.server_scheduling}, {priority}; "
        "Ctrl-C to quit)",
        flush=True,
    )
    if ws.api is not None:
        print(
            f"REST API: {ws.api.url}/api/v1 (Authorization: Bearer <the same token>; docs {ws.api.url}/docs, "
            f"landing page {ws.api.url}/)",
            flush=True,
        )
    try:
        while not done.wait(0.2):
            pass
        _say("shutting down…")
    finally:
        ws.close()
    _say("stopped.")
    return 0
