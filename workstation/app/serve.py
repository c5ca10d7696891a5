"""``workstation serve``: the control service, the viser scene and the REST API, until Ctrl-C.

Starts the control loop in its own process (``loop_process.ControlProcess``, rate ``--rate``,
SCHED_FIFO when the OS allows), the viser server on ``--host:--port``, the scene
update thread and the API (uvicorn on a thread, ``--api-host:--api-port``, bearer token from
``workstation.api.auth``); prints the URLs. SIGINT/SIGTERM stop the threads and the control process, close
the servers and exit 0.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from types import FrameType

from workstation.api import ApiServer
from workstation.core import other_cpus, scheduled, threads_off_cpu
from workstation.hardware import ConfigError, HardwareConfig, load_hardware_config
from workstation.headless import SEED_SCENARIO, load_scenario
from workstation.recording import RecordingManager, default_recordings_dir
from workstation.scene import SCENE_HZ
from workstation.service import ControlProcess, ServiceError


@dataclass
class Workstation:
    """A running workstation: service + viser server + scene viewer."""

    service: ControlProcess
    server: object
    viewer: object
    api: ApiServer | None = None
    recordings: RecordingManager | None = None
    #: How the scene, API and recording threads are scheduled ("SCHED_RR 1", "normal", or why not).
    server_scheduling: str = "normal"

    @property
    def port(self) -> int:
        return int(self.server.get_port())  # type: ignore[attr-defined]

    def close(self) -> None:
        """Finish a running recording's files first, then stop the API, the scene thread, the
        control loop and the server; every step runs even if one before it fails (idempotent)."""
        steps = [self.recordings.close] if self.recordings is not None else []
        steps += [self.api.stop] if self.api is not None else []
        steps += [self.viewer.stop, self.service.stop, self.server.stop]  # type: ignore[attr-defined]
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
) -> Workstation:
    """Dock, start the loop, open the viser server and the scene, and the API if ``api_port`` is
    given (with ``token``, required then); returns when all run. ``fifo_priority``: SCHED_FIFO
    priority asked for the loop (None: normal scheduling). ``hardware``: drive the real robot
    (or the peers) with these settings instead of the simulation. Recordings (GUI and API) go to
    ``recordings_dir`` (default ``recording.manager.default_recordings_dir()``). ``loop_cpu``,
    ``idle_poll``: pin the control process to a CPU and keep it from idling (``ControlProcess``).
    The scene, API and recording threads keep off the loop's CPU when it is pinned (``threads_off_cpu``).
    ``server_rt_priority``: run the scene, API and recording threads at this SCHED_RR priority
    (``core.realtime.scheduled``; the control process is launched first, so it does not inherit it);
    ``Workstation.server_scheduling`` says what the OS allowed."""
    import viser

    from workstation.scene import SceneViewer

    service = ControlProcess(
        rate_hz=rate_hz, fifo_priority=fifo_priority, hardware=hardware, loop_cpu=loop_cpu, idle_poll=idle_poll
    )
    if api_port is not None and token is None:
        raise ValueError("the API needs a token")
    service.launch()  # the child docks while this process opens the scene server
    sched: list[str] = []
    with scheduled(os.SCHED_RR, server_rt_priority, sched), threads_off_cpu(service.loop_cpu):
        try:
            server = viser.ViserServer(host=host, port=port, label="SDM workstation", verbose=False)
            service.wait_ready()
        except (OSError, ServiceError):
            service.stop()
            raise
        # Recording: reads the service through snapshot()/snapshots_since() only; records the scene too.
        recordings = RecordingManager(service, recordings_dir or default_recordings_dir(), scene_server=server)
        lesion_path = load_scenario(SEED_SCENARIO).lesion_path()
        viewer = SceneViewer(server, service, scene_hz=scene_hz, recordings=recordings, lesion_path=lesion_path)
        viewer.start()
        ws = Workstation(service, server, viewer, recordings=recordings, server_scheduling=", ".join(sched) or "normal")
        gc.collect()
        gc.freeze()  # the start-up heap out of later full collections (~20 ms stalls of the scene and API)
        if api_port is not None:
            from workstation.api import create_app

            assert token is not None
            app = create_app(service, token, lease_timeout_s=lease_timeout_s, scene_port=ws.port, recordings=recordings)
            api = ApiServer(app, api_host, api_port)
            try:
                api.start()
            except OSError:
                ws.close()
                raise
            ws.api = api
    return ws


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
) -> int:
    """CLI entry: run until SIGINT/SIGTERM; exit 0 after a clean shutdown (``api_port`` None: no API)."""
    from workstation.api import TokenError, load_or_create_token
    from workstation.core import check_cpu, resolve_idle_poll

    t0 = time.perf_counter()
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
    hardware = None
    if hardware_config is not None:
        try:
            hardware = load_hardware_config(hardware_config, rate_hz)
        except ConfigError as exc:
            print(f"error: hardware config {exc}", file=sys.stderr)
            return 2
    priority = raise_priority()
    token = None
    if api_port is not None:
        try:
            src = load_or_create_token()
        except (TokenError, OSError) as exc:
            print(f"error: API token: {exc}", file=sys.stderr)
            return 2
        token = src.token
        if src.created:
            print(f"API token (stored in {src.path}, shown once): {src.token}", flush=True)
        else:
            print(f"API token: from {'$WORKSTATION_TOKEN' if src.origin == 'env' else src.path}", flush=True)
    try:
        ws = start_workstation(
            host,
            port,
            rate_hz,
            api_host=api_host,
            api_port=api_port,
            token=token,
            lease_timeout_s=lease_timeout_s,
            hardware=hardware,
            loop_cpu=loop_cpu,
            idle_poll=poll,
            server_rt_priority=SERVER_RT_PRIORITY,
        )
    except OSError as exc:
        where = f"{host}:{port}" if api_port is None else f"{host}:{port} / {api_host}:{api_port}"
        print(f"error: cannot serve on {where}: {exc}", file=sys.stderr)
        return 2
    except ServiceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"SDM workstation ready in {time.perf_counter() - t0:.1f} s: open http://{host}:{ws.port} "
        f"({'HARDWARE: ' + hardware.arm.host if hardware else 'simulated robot'}; "
        f"control loop {rate_hz:g} Hz in its own process, {ws.service.scheduling}"
        f"{idle_poll_cost(poll, ws.service.loop_cpu)}"
        f"{_keep_off_hint(ws.service.loop_cpu)}; "
        f"scene and API {ws.server_scheduling}, {priority}; "
        "Ctrl-C to quit)",
        flush=True,
    )
    if ws.api is not None:
        print(f"REST API: {ws.api.url}/api/v1 (docs {ws.api.url}/docs, landing page {ws.api.url}/)", flush=True)
    done = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    while not done.wait(0.2):
        pass
    print("shutting down…", flush=True)
    ws.close()
    print("stopped.", flush=True)
    return 0
