"""The REST and WebSocket API (FastAPI), one more target source and state reader of the service.

``create_app(service, token)`` returns the app; routes live under ``/api/v1`` (OpenAPI at
``/docs``, the landing page at ``/``). The API never commands the drivers: it calls the
``ControlService``'s public methods, which post requests to the control loop.

Who may do what:

- every route except ``GET /api/v1/health`` (and the landing page) needs
  ``Authorization: Bearer <token>``; a missing *or* wrong token gets **401** (the same answer for
  both, so a caller learns nothing from it); the WebSocket takes ``?token=`` or the header and
  closes with code 4401 instead;
- a REST client is its token plus an optional ``X-Client-Id`` header: its lease id is ``rest``
  (no header) or ``rest:<X-Client-Id>``;
- the control lease is the service's single lease, the one the browser panel uses. Commands that
  move the robot need it; a client without it gets **409** naming the holder. The e-stop is open
  to every authenticated client;
- a REST holder that makes no request for longer than ``lease_timeout_s`` loses the lease: the
  service releases it, which disables motion and drops the target/path (the tip holds);
- bad input gets **422** naming the field: schema errors (NaN/∞, wrong lengths, unknown fields,
  bounds) and state-dependent ones (targets or path points outside the tool's reachable
  workspace for the current entry, path speeds above the tip speed limit in force).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import secrets
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, Header, Path, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from workstation.api.schemas import (
    ConfigOut,
    ConfigPatch,
    ControlOut,
    EntryIn,
    EntryOut,
    ErrorOut,
    HealthOut,
    PathIn,
    PathStatus,
    RecordingOut,
    StateOut,
    TargetIn,
    TargetOut,
)
from workstation.control.trajectory import Polyline
from workstation.control.workspace import ToolWorkspace
from workstation.core.state_schema import state_out
from workstation.recording import manager as rec_files
from workstation.recording.manager import ID_PATTERN, RecordingBusyError, RecordingInfo, RecordingManager
from workstation.recording.reader import RecordingError
from workstation.service.errors import NotHolderError, ServiceError
from workstation.service.port import ControlPort

API_PREFIX = "/api/v1"
WEB_STATIC = FsPath(__file__).resolve().parents[2] / "web_static"
#: WebSocket stream rate: default and largest [Hz].
STREAM_HZ_DEFAULT = 50.0
STREAM_HZ_MAX = 100.0
#: Paths whose geometry the API remembers for ``GET /paths/{id}``.
PATHS_KEPT = 256
#: Unreachable points listed in one 422 message.
UNREACHABLE_LISTED = 5

_CLIENT_ID_PATTERN = r"^[A-Za-z0-9_.\-]{1,64}$"


class ApiError(Exception):
    """An error answer: HTTP status, short code, message naming the field, holder (409)."""

    def __init__(
        self, status: int, error: str, detail: str, field: str | None = None, holder: str | None = None
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.body = ErrorOut(error=error, detail=detail, field=field, holder=holder)


def _responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    text = {
        401: "missing or wrong bearer token",
        404: "no such path or recording id (or that file of the recording does not exist)",
        409: "the caller does not hold the control lease (the holder is named), or the state forbids it",
        422: "invalid input; the message names the field",
    }
    return {c: {"model": ErrorOut, "description": text[c]} for c in codes}


def _loc(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


@dataclass
class _PathMeta:
    line: Polyline
    speed_m_s: float


class _Api:
    """The app's state: the service, the token, REST clients' last requests, path geometry."""

    def __init__(self, service: ControlPort, token: str, lease_timeout_s: float) -> None:
        if not (math.isfinite(lease_timeout_s) and lease_timeout_s > 0):
            raise ValueError(f"lease_timeout_s must be positive, got {lease_timeout_s}")
        self.service = service
        self.token = token
        self.lease_timeout_s = float(lease_timeout_s)
        self.lock = threading.Lock()
        self.last_request: dict[str, float] = {}
        self.in_flight: dict[str, int] = {}
        self.paths: dict[int, _PathMeta] = {}
        self._workspaces: dict[tuple[int, float], ToolWorkspace] = {}
        self.started = time.monotonic()
        self.lease_expiries = 0

    # -- auth and the lease timeout ------------------------------------------------------------
    def token_ok(self, given: str | None) -> bool:
        return given is not None and secrets.compare_digest(given.encode(), self.token.encode())

    def begin(self, client_id: str) -> None:
        """A request of ``client_id`` starts: it counts as activity until it ends."""
        with self.lock:
            self.last_request[client_id] = time.monotonic()
            self.in_flight[client_id] = self.in_flight.get(client_id, 0) + 1

    def end(self, client_id: str) -> None:
        with self.lock:
            self.last_request[client_id] = time.monotonic()
            n = self.in_flight.get(client_id, 1) - 1
            if n > 0:
                self.in_flight[client_id] = n
            else:
                self.in_flight.pop(client_id, None)

    def expire_lease(self) -> bool:
        """Release the lease of a silent REST holder; True if it did."""
        holder = self.service.holder
        if holder is None or not is_rest_id(holder):
            return False
        with self.lock:
            seen = self.last_request.get(holder, self.started)
            busy = self.in_flight.get(holder, 0) > 0
        if busy or time.monotonic() - seen <= self.lease_timeout_s:
            return False
        self.service.client_disconnected(holder)
        self.lease_expiries += 1
        return True

    # -- reachability --------------------------------------------------------------------------
    def workspace(self) -> ToolWorkspace:
        svc = self.service
        key = (svc.snapshot().hole_index, svc.settings.entry_cone_deg)
        ws = self._workspaces.get(key)
        if ws is None:
            hole = svc.holes[key[0]]
            ws = ToolWorkspace(
                svc.model.snake, svc.model.tool, np.asarray(hole.point_m), np.asarray(hole.axis), math.radians(key[1])
            )
            self._workspaces[key] = ws
        return ws

    def path_status(self, path_id: int) -> PathStatus:
        meta = self.paths.get(path_id)
        if meta is None:
            raise ApiError(404, "not_found", f"no path with id {path_id} (ids come from POST /paths)", "path.path_id")
        outcome = self.service.path_outcome(path_id)
        if outcome is not None:
            state, fraction = outcome
        else:
            snap = self.service.snapshot()
            if snap.path_id == path_id:
                fraction = snap.path_progress
                state = "running" if fraction > 0 else "approaching"
            else:  # posted, not yet picked up by the loop
                state, fraction = "approaching", 0.0
        fraction = min(max(float(fraction), 0.0), 1.0)
        line = meta.line
        return PathStatus(
            id=path_id,
            index=line.segment_index(fraction * line.length_m),
            fraction=fraction,
            state=state,  # type: ignore[arg-type]
            length_m=line.length_m,
            speed_m_s=meta.speed_m_s,
        )

    def fresh_state(self, timeout_s: float = 0.25) -> BaseModel:
        """The state after the next period (so a command's effect shows), or the latest one."""
        svc = self.service
        seq0 = svc.snapshot().seq
        if svc.running:
            t_end = time.monotonic() + timeout_s
            while svc.snapshot().seq <= seq0 + 1 and time.monotonic() < t_end:
                time.sleep(svc.period_s / 2)
        return state_out(svc.snapshot())


def is_rest_id(client_id: str) -> bool:
    """True for lease ids the API hands out (``rest`` or ``rest:<X-Client-Id>``)."""
    return client_id == "rest" or client_id.startswith("rest:")


def _not_holder(api: _Api, exc: ServiceError) -> ApiError:
    return ApiError(409, "not_holder", str(exc), holder=api.service.holder)


_bearer = HTTPBearer(auto_error=False, description="the workstation's API token")


def _client_id(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    x_client_id: Annotated[
        str | None,
        Header(
            alias="X-Client-Id",
            pattern=_CLIENT_ID_PATTERN,
            description="optional name of this REST client (its lease id is rest:<name>)",
        ),
    ] = None,
) -> Iterator[str]:
    """The caller's lease id after checking its token (401 otherwise); the request (from its
    start to its end, e.g. a docking that takes seconds) counts as the client's activity."""
    api: _Api = request.app.state.api
    if credentials is None or not api.token_ok(credentials.credentials):
        raise ApiError(401, "unauthorized", "missing or wrong bearer token (Authorization: Bearer <token>)")
    cid = "rest" if x_client_id is None else f"rest:{x_client_id}"
    api.expire_lease()
    api.begin(cid)
    try:
        yield cid
    finally:
        api.end(cid)


Client = Annotated[str, Depends(_client_id)]
PathId = Annotated[int, Path(ge=1, le=2**31, description="id from POST /paths")]
RecId = Annotated[str, Path(pattern=ID_PATTERN, description="id from POST /recordings (YYYYmmdd-HHMMSS[-n])")]
_MEDIA = {
    rec_files.MCAP: "application/octet-stream",
    rec_files.CSV: "text/csv",
    rec_files.VISER: "application/octet-stream",
    rec_files.HTML: "text/html",
}


def create_app(
    service: ControlPort,
    token: str,
    lease_timeout_s: float = 5.0,
    scene_port: int | None = None,
    watchdog: bool = True,
    recordings: RecordingManager | None = None,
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
    """
    api = _Api(service, token, lease_timeout_s)
    own_dir: Any = None
    if recordings is None:
        import tempfile

        own_dir = tempfile.TemporaryDirectory(prefix="sdm-recordings-")
        recordings = RecordingManager(service, own_dir.name)
    recs: RecordingManager = recordings

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        stop = threading.Event()
        thread = None
        if watchdog:

            def _watch() -> None:
                while not stop.wait(min(0.1, api.lease_timeout_s / 10)):
                    api.expire_lease()

            thread = threading.Thread(target=_watch, name="api-lease-watchdog", daemon=True)
            thread.start()
        yield
        stop.set()
        if thread is not None:
            thread.join(1.0)
        if own_dir is not None:
            recs.close()
            own_dir.cleanup()

    app = FastAPI(
        title="SDM workstation API",
        version="1.0.0",
        description=__doc__,
        lifespan=lifespan,
    )
    app.state.api = api
    app.state.recordings = recs

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(exc.body.model_dump(), status_code=exc.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [dict(e) for e in exc.errors()]
        for e in errors:
            if e.get("type") == "json_invalid":  # loc = ("body", character offset)
                e["msg"] = f"JSON decode error at character {e['loc'][-1]}"
                e["loc"] = ("body",)
        parts = [f"{_loc(e.get('loc', ()))}: {e.get('msg', 'invalid')}" for e in errors[:5]]
        if len(errors) > 5:
            parts.append(f"(+{len(errors) - 5} more)")
        first = _loc(errors[0].get("loc", ())) if errors else None
        body = ErrorOut(error="invalid", detail="; ".join(parts) or "invalid request", field=first)
        return JSONResponse(body.model_dump(), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        body = ErrorOut(error="not_found" if exc.status_code == 404 else "http", detail=str(exc.detail))
        return JSONResponse(body.model_dump(), status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(NotHolderError)
    async def _service_not_holder(request: Request, exc: NotHolderError) -> JSONResponse:
        return JSONResponse(_not_holder(api, exc).body.model_dump(), status_code=409)

    @app.exception_handler(ServiceError)
    async def _service_conflict(request: Request, exc: ServiceError) -> JSONResponse:
        body = ErrorOut(error="conflict", detail=str(exc), holder=api.service.holder)
        return JSONResponse(body.model_dump(), status_code=409)

    r = APIRouter(prefix=API_PREFIX, dependencies=[Depends(_client_id)], responses=_responses(401, 422))

    # ------------------------------------------------------------------ no auth ---------------
    @app.get(f"{API_PREFIX}/health", response_model=HealthOut, tags=["state"])
    def health() -> HealthOut:
        """Liveness (no token needed)."""
        return HealthOut(running=service.running, seq=service.snapshot().seq, scene_port=scene_port)

    @app.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(WEB_STATIC / "index.html", media_type="text/html")

    @app.get("/recordings/{rec_id}", include_in_schema=False)
    def replay_page(rec_id: RecId) -> FileResponse:
        """The replay page of a recording (stable URL; the page asks for the token)."""
        if recs.get(rec_id) is None:
            raise ApiError(404, "not_found", f"no recording with id {rec_id}", "path.rec_id")
        return FileResponse(WEB_STATIC / "replay.html", media_type="text/html")

    @app.get("/viser-client/", include_in_schema=False)
    def viser_client() -> FileResponse:
        """viser's own built client (from the installed package): plays ``?playbackPath=<url>``."""
        import viser

        return FileResponse(FsPath(viser.__file__).parent / "client" / "build" / "index.html", media_type="text/html")

    if WEB_STATIC.is_dir():
        app.mount("/static", StaticFiles(directory=WEB_STATIC), name="static")

    # ------------------------------------------------------------------ state -----------------
    @r.get("/state", response_model=StateOut, tags=["state"])
    def state() -> BaseModel:
        """The latest snapshot of the control loop (world frame, SI units)."""
        return state_out(service.snapshot())

    # ------------------------------------------------------------------ motion ----------------
    @r.put("/target", response_model=TargetOut, tags=["motion"], responses=_responses(409, 422))
    def put_target(body: TargetIn, cid: Client) -> TargetOut:
        """Post a tip target [m]; the reference moves toward it at the tip speed limit (stops a path)."""
        p = np.asarray(body.position_m, dtype=float)
        if service.holder != cid:  # the lease before the geometry: a non-holder learns who holds it
            raise ApiError(409, "not_holder", f"{cid} does not hold control", holder=service.holder)
        why = api.workspace().why_unreachable(p)
        if why is not None:
            raise ApiError(
                422, "unreachable", f"body.position_m: outside the reachable workspace: {why}", "body.position_m"
            )
        service.set_target(cid, p)
        return TargetOut(position_m=p.tolist())

    @r.post("/paths", response_model=PathStatus, status_code=201, tags=["motion"], responses=_responses(409, 422))
    def post_path(body: PathIn, cid: Client) -> PathStatus:
        """Run a path once (approach its first point, then follow it); returns its id and status."""
        if service.holder != cid:
            raise ApiError(409, "not_holder", f"{cid} does not hold control", holder=service.holder)
        vmax = service.settings.reference_speed_max_m_s
        if body.speed_m_s is not None and body.speed_m_s > vmax:
            raise ApiError(
                422,
                "invalid",
                f"body.speed_m_s: {body.speed_m_s} m/s is above {vmax:.4g} m/s, 90 % of the tip speed limit "
                f"{service.settings.tip_speed_max_m_s} m/s",
                "body.speed_m_s",
            )
        pts = np.asarray(body.points_m, dtype=float)
        bad = api.workspace().check_path(pts)
        if bad:
            listed = "; ".join(
                f"body.points_m[{u.index}] = ({u.position_m[0]:.4f}, {u.position_m[1]:.4f}, {u.position_m[2]:.4f}) m: "
                f"{u.reason}"
                for u in bad[:UNREACHABLE_LISTED]
            )
            more = f" (+{len(bad) - UNREACHABLE_LISTED} more)" if len(bad) > UNREACHABLE_LISTED else ""
            raise ApiError(
                422,
                "unreachable",
                f"{len(bad)} of {len(pts)} points outside the reachable workspace: {listed}{more}",
                f"body.points_m[{bad[0].index}]",
            )
        speed = vmax if body.speed_m_s is None else body.speed_m_s
        line = Polyline.through(pts, closed=body.closed)
        path_id = service.run_path(cid, pts, speed, body.closed)
        recs.note_path(path_id, pts, speed, body.closed)
        with api.lock:
            api.paths[path_id] = _PathMeta(line, speed)
            while len(api.paths) > PATHS_KEPT:
                del api.paths[next(iter(api.paths))]
        return api.path_status(path_id)

    @r.get("/paths/{path_id}", response_model=PathStatus, tags=["motion"], responses=_responses(404, 422))
    def get_path(path_id: PathId) -> PathStatus:
        """Progress of a path: segment index, fraction of its length done, state."""
        return api.path_status(path_id)

    @r.delete("/paths/{path_id}", response_model=PathStatus, tags=["motion"], responses=_responses(404, 409, 422))
    def delete_path(path_id: PathId, cid: Client) -> PathStatus:
        """Cancel a path: the tip holds where it is (an ended path's status is returned as is)."""
        status = api.path_status(path_id)
        if status.state in ("approaching", "running"):
            service.stop_path(cid)
            status = api.path_status(path_id)
        return status

    # ------------------------------------------------------------------ lease and modes -------
    def _control(cid: str) -> ControlOut:
        return ControlOut(holder=service.holder, client_id=cid, lease_timeout_s=api.lease_timeout_s)

    @r.post("/control", response_model=ControlOut, tags=["lease"], responses=_responses(409, 422))
    def take_control(cid: Client) -> ControlOut:
        """Take the single control lease (409 naming the holder if someone else has it)."""
        service.take_control(cid)
        return _control(cid)

    @r.delete("/control", response_model=ControlOut, tags=["lease"], responses=_responses(409, 422))
    def release_control(cid: Client) -> ControlOut:
        """Give the lease back: motion is disabled and a running path stops."""
        service.release_control(cid)
        return _control(cid)

    @r.post("/enable", response_model=StateOut, tags=["lease"], responses=_responses(409, 422))
    def enable(cid: Client) -> BaseModel:
        """Enable motion (holder only; 409 while the e-stop is latched). Returns the state after it."""
        service.enable(cid)
        return api.fresh_state()

    @r.post("/disable", response_model=StateOut, tags=["lease"], responses=_responses(409, 422))
    def disable(cid: Client) -> BaseModel:
        """Disable motion (holder only): the robot stops where it is."""
        service.disable(cid)
        return api.fresh_state()

    @r.post("/estop", response_model=StateOut, tags=["lease"], responses=_responses(422))
    def estop(cid: Client) -> BaseModel:
        """E-stop, open to every authenticated client: stops at once and latches."""
        service.estop(cid)
        return api.fresh_state()

    @r.post("/estop/reset", response_model=StateOut, tags=["lease"], responses=_responses(409, 422))
    def estop_reset(cid: Client) -> BaseModel:
        """Clear the e-stop latch (holder only); motion stays disabled until POST /enable."""
        service.reset_estop(cid)
        return api.fresh_state()

    # ------------------------------------------------------------------ entries ---------------
    def _entries() -> list[EntryOut]:
        docked = service.snapshot().hole_index
        return [
            EntryOut(
                index=i,
                name=h.name,
                point_m=list(h.point_m),
                axis=list(h.axis),
                latitude_deg=h.latitude_deg,
                longitude_deg=h.longitude_deg,
                docked=i == docked,
            )
            for i, h in enumerate(service.holes)
        ]

    @r.get("/entries", response_model=list[EntryOut], tags=["entries"])
    def entries() -> list[EntryOut]:
        """The cup's screw holes (RCM points and axes into the body)."""
        return _entries()

    @r.put("/entry", response_model=EntryOut, tags=["entries"], responses=_responses(409, 422))
    def put_entry(body: EntryIn, cid: Client) -> EntryOut:
        """Dock into a screw hole (holder only, motion disabled; the first dock per hole takes ~4 s)."""
        names = [h.name for h in service.holes]
        if body.name is not None:
            if body.name not in names:
                raise ApiError(422, "invalid", f"body.name: no hole named {body.name!r} (have {names})", "body.name")
            idx = names.index(body.name)
        else:
            idx = int(body.index)  # type: ignore[arg-type]
            if idx >= len(names):
                raise ApiError(422, "invalid", f"body.index: must be in 0..{len(names) - 1}, got {idx}", "body.index")
        if service.holder != cid:
            raise ApiError(409, "not_holder", f"{cid} does not hold control", holder=service.holder)
        service.redock(cid, idx)
        t_end = time.monotonic() + 1.0
        while service.running and service.snapshot().hole_index != idx and time.monotonic() < t_end:
            time.sleep(service.period_s)
        return _entries()[idx]

    # ------------------------------------------------------------------ config ----------------
    def _config() -> ConfigOut:
        s = service.settings
        return ConfigOut(
            eps_m=s.eps_m,
            polygon_sides=s.polygon_sides,
            weights=list(s.weights),
            tip_speed_max_m_s=s.tip_speed_max_m_s,
            cable_speed_max_m_s=s.cable_speed_max_m_s,
            entry_cone_deg=s.entry_cone_deg,
            rcm_centering_weight=s.rcm_centering_weight,
            posture_weight=s.posture_weight,
            joint_speed_max_rad_s=list(s.joint_speed_max_rad_s),
            relinearizations=s.relinearizations,
        )

    @r.get("/config", response_model=ConfigOut, tags=["config"])
    def get_config() -> ConfigOut:
        """Controller settings in force."""
        return _config()

    @r.patch("/config", response_model=ConfigOut, tags=["config"], responses=_responses(409, 422))
    def patch_config(body: ConfigPatch, cid: Client) -> ConfigOut:
        """Change controller settings (holder only); swapped in by the loop at the next period."""
        changes: dict[str, Any] = body.model_dump(exclude_none=True)
        if "weights" in changes:
            changes["weights"] = tuple(changes["weights"])
        if service.holder != cid:
            raise ApiError(409, "not_holder", f"{cid} does not hold control", holder=service.holder)
        if changes:
            try:
                service.update_settings(cid, **changes)
            except NotHolderError:
                raise
            except ServiceError as exc:
                raise ApiError(422, "invalid", f"body: {exc}", "body") from None
        return _config()

    # ------------------------------------------------------------------ recordings ------------
    def _rec_out(info: RecordingInfo) -> RecordingOut:
        base = f"{API_PREFIX}/recordings/{info.id}/files"
        return RecordingOut(
            id=info.id,
            state=info.state,  # type: ignore[arg-type]
            started_unix_s=info.started_unix_s,
            duration_s=info.duration_s,
            frames=info.frames,
            gaps=info.gaps,
            mcap_bytes=info.mcap_bytes,
            viser_bytes=info.viser_bytes,
            size_bytes=info.size_bytes,
            scene=info.scene,
            started_by=info.started_by,
            error=info.error,
            files=list(info.files),
            downloads={f: f"{base}/{f}" for f in info.files},
            replay_url=f"/recordings/{info.id}" if info.scene else None,
        )

    def _rec(rec_id: str) -> RecordingInfo:
        info = recs.get(rec_id)
        if info is None:
            detail = f"no recording with id {rec_id} (ids come from POST /recordings)"
            raise ApiError(404, "not_found", detail, "path.rec_id")
        return info

    @r.post(
        "/recordings", response_model=RecordingOut, status_code=201, tags=["recordings"], responses=_responses(409, 422)
    )
    def start_recording(cid: Client) -> RecordingOut:
        """Start recording telemetry (MCAP) and the 3D scene (``.viser``); 409 while one runs."""
        try:
            return _rec_out(recs.start(started_by=cid))
        except RecordingBusyError as exc:
            raise ApiError(409, "conflict", str(exc)) from None
        except OSError as exc:  # the recordings folder is not writable, the disk is full, ...
            raise ApiError(409, "conflict", f"cannot start a recording: {exc}") from None

    @r.get("/recordings", response_model=list[RecordingOut], tags=["recordings"])
    def list_recordings() -> list[RecordingOut]:
        """Recordings (running and on disk), newest first."""
        return [_rec_out(i) for i in recs.list()]

    @r.get("/recordings/{rec_id}", response_model=RecordingOut, tags=["recordings"], responses=_responses(404, 422))
    def get_recording(rec_id: RecId) -> RecordingOut:
        """One recording: state, elapsed time, frames, sizes, downloads."""
        return _rec_out(_rec(rec_id))

    @r.post(
        "/recordings/{rec_id}/stop", response_model=RecordingOut, tags=["recordings"], responses=_responses(404, 422)
    )
    def stop_recording(rec_id: RecId) -> RecordingOut:
        """Stop a recording (writes the MCAP's summary and the ``.viser``); a finished one is returned as is."""
        _rec(rec_id)
        try:
            return _rec_out(recs.stop(rec_id))
        except KeyError:
            raise ApiError(404, "not_found", f"no recording with id {rec_id}", "path.rec_id") from None

    app.include_router(r)

    def _download_auth(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
        token: Annotated[
            str | None, Query(max_length=256, description="the API token, for links (instead of the header)")
        ] = None,
    ) -> None:
        given = credentials.credentials if credentials is not None else None
        if not (api.token_ok(given) or api.token_ok(token)):
            raise ApiError(401, "unauthorized", "missing or wrong token (Authorization: Bearer <token> or ?token=)")

    dl = APIRouter(prefix=API_PREFIX, dependencies=[Depends(_download_auth)], responses=_responses(401, 422))

    @dl.get(
        "/recordings/{rec_id}/files/{name}",
        tags=["recordings"],
        response_class=FileResponse,
        responses={
            200: {
                "description": "the file",
                "content": {"application/octet-stream": {}, "text/csv": {}, "text/html": {}},
            },
            **_responses(404, 409, 422),
        },
    )
    def download(
        rec_id: RecId,
        name: Annotated[
            Literal["telemetry.mcap", "frames.csv", "scene.viser", "replay.html"], Path(description="which file")
        ],
    ) -> FileResponse:
        """Download a finished recording: the MCAP, its frames.csv columns, the ``.viser`` scene, or
        a self-contained replay HTML (plays from disk). CSV and HTML are made on first request."""
        _rec(rec_id)
        try:
            path = recs.file(rec_id, name)
        except RecordingBusyError as exc:
            raise ApiError(409, "conflict", str(exc)) from None
        except KeyError:
            raise ApiError(404, "not_found", f"recording {rec_id} has no {name}", "path.name") from None
        except (RecordingError, OSError) as exc:  # e.g. an unreadable MCAP: say so, never a 500
            raise ApiError(409, "conflict", f"recording {rec_id}: cannot make {name}: {exc}") from None
        return FileResponse(path, media_type=_MEDIA[name], filename=f"{rec_id}-{name}")

    app.include_router(dl)

    # ------------------------------------------------------------------ stream ----------------
    @app.websocket(f"{API_PREFIX}/stream")
    async def stream(ws: WebSocket) -> None:
        """State snapshots as JSON text frames (``StateOut``) at ``?hz=`` (default 50, ≤ 100) Hz.

        Auth: ``?token=<token>`` or ``Authorization: Bearer <token>``; a bad token closes with
        4401, a bad ``hz`` with 4422 (the reason says why).
        """
        await ws.accept()
        given = ws.query_params.get("token")
        header = ws.headers.get("authorization", "")
        if given is None and header.lower().startswith("bearer "):
            given = header[7:].strip()
        if not api.token_ok(given):
            await ws.close(code=4401, reason="missing or wrong token (?token= or Authorization: Bearer)")
            return
        try:
            hz = float(ws.query_params.get("hz", STREAM_HZ_DEFAULT))
        except ValueError:
            hz = math.nan
        if not (math.isfinite(hz) and 0 < hz <= STREAM_HZ_MAX):
            await ws.close(code=4422, reason=f"hz: must be a number in (0, {STREAM_HZ_MAX:g}]")
            return
        period = 1.0 / hz
        send: Callable[[str], Any] = ws.send_text
        next_t = time.monotonic()
        try:
            while True:
                await send(state_out(service.snapshot()).model_dump_json())
                next_t += period
                delay = next_t - time.monotonic()
                if delay < -period:  # fell behind (slow client): do not burst to catch up
                    next_t = time.monotonic()
                    delay = 0.0
                await asyncio.sleep(max(delay, 0.0))
        except (WebSocketDisconnect, RuntimeError, OSError):
            return

    return app
