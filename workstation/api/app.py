"""The REST and WebSocket API app (FastAPI): ``create_app(service, token)`` wires it.

It builds the per-app ``ApiContext``, includes one router per resource (``api.routes``), registers
the error handlers (``api.errors``) and runs the lease watchdog during the app's lifespan.
``API_DESCRIPTION`` (the OpenAPI description, at ``/docs``) says who may do what; docs/api.md
maps the modules.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import AsyncIterator

from fastapi import FastAPI

from workstation.api.context import ApiContext
from workstation.api.errors import add_error_handlers
from workstation.api.routes import (
    config,
    control,
    coverage,
    entries,
    fixtures,
    motion,
    pages,
    plan,
    recordings,
    state,
)
from workstation.recording import RecordingManager
from workstation.service import ControlPort, CoverageTracker

API_DESCRIPTION = """The REST and WebSocket API (FastAPI), one more target source and state reader of the service.

``create_app(service, token)`` returns the app; routes live under ``/api/v1`` (OpenAPI at
``/docs``, the landing page at ``/``). The API never commands the drivers: it calls the
``ControlService``'s public methods, which post requests to the control loop.

Who may do what:

- every route except ``GET /api/v1/health`` (and the landing page) needs
  ``Authorization: Bearer <token>``; a missing *or* wrong token gets **401** (the same answer for
  both, so a caller learns nothing from it); the WebSocket takes ``?token=`` or the header and
  closes with code 4401 instead;
- the control lease is the service's single lease, the one the browser panel uses. ``POST
  /control`` takes it and answers a new secret ``lease_id`` (each REST lease is its own); the
  holder's commands carry it as ``X-Lease-Id``. Commands that move the robot need it; a caller
  without it gets **409** naming the holder (``rest#N`` or ``rest:<X-Client-Id>#N``). The e-stop
  is open to every authenticated client; resetting it needs the lease;
- deadman: while motion is enabled the holder must send a command or ``POST /control/heartbeat``
  at least every 0.5 s, or the control loop disables motion (and stops a path). Reads
  (``GET /state``, the stream) never count as anyone's heartbeat;
- a REST holder that sends no command for longer than ``lease_timeout_s`` loses the lease: the
  service releases it, which disables motion and drops the target/path (the tip holds);
- bad input gets **422** naming the field: schema errors (NaN/∞, wrong lengths, unknown fields,
  bounds) and state-dependent ones (targets or path points outside the tool's reachable
  workspace for the current entry, path speeds above the tip speed limit in force).
"""

#: The routers' builders, in the order the OpenAPI schema lists their paths.
ROUTERS = (
    state.router,
    motion.router,
    control.router,
    entries.router,
    fixtures.router,
    coverage.router,
    config.router,
    recordings.router,
    plan.router,
    pages.router,
)


def _watch_leases(ctx: ApiContext, stop: threading.Event) -> None:
    """Expire silent REST leases until ``stop`` is set (a tenth of the timeout, at most 0.1 s apart)."""
    while not stop.wait(min(0.1, ctx.lease_timeout_s / 10)):
        ctx.expire_lease()


def create_app(
    service: ControlPort,
    token: str,
    lease_timeout_s: float = 5.0,
    scene_port: int | None = None,
    watchdog: bool = True,
    recordings: RecordingManager | None = None,
    coverage_tracker: CoverageTracker | None = None,
) -> FastAPI:
    """The API app for a (running) service.

    Args:
        service: the control service (the app reads its snapshots and posts requests).
        token: the bearer token every route but ``/health`` requires.
        lease_timeout_s: a REST lease holder silent this long loses the lease [s].
        scene_port: port of the viser scene, for the landing page's link (None: not served).
        watchdog: run the lease watchdog thread while the app's lifespan runs (every request
            also checks the lease, so without it an expired lease lapses at the next request).
        recordings: the recording sessions (shared with the GUI); None: the app makes its own,
            telemetry only, in a temporary folder removed when the app's lifespan ends.
        coverage_tracker: the lesion's coverage (shared with the scene); None: the app runs its own
            during its lifespan.
    """
    ctx = ApiContext(service, token, lease_timeout_s, recordings, scene_port, coverage_tracker)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        stop = threading.Event()
        thread = None
        if watchdog:
            thread = threading.Thread(target=_watch_leases, args=(ctx, stop), name="api-lease-watchdog", daemon=True)
            thread.start()
        ctx.start_coverage()
        yield
        stop.set()
        if thread is not None:
            thread.join(1.0)
        ctx.close()

    app = FastAPI(title="SDM workstation API", version="1.0.0", description=API_DESCRIPTION, lifespan=lifespan)
    app.state.api = ctx
    app.state.recordings = ctx.recordings
    add_error_handlers(app, service)
    for router in ROUTERS:
        app.include_router(router(ctx))
    pages.mount_static(app)
    return app
