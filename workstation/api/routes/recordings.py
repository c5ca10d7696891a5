"""Recording routes: start, list, get, stop a recording, and download its files.

Downloads take the token as the header or as ``?token=`` (so a plain link works); CSV and the
replay HTML are made from the MCAP on first request. A disk that cannot take a recording's
files (full, not writable) is a 507 ``insufficient_storage`` naming the file.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query
from fastapi.responses import FileResponse
from fastapi.security import HTTPAuthorizationCredentials

from workstation.api.context import ApiContext
from workstation.api.deps import API_PREFIX, Client, RecId, api_router, bearer
from workstation.api.errors import ApiError, error_responses
from workstation.api.schemas import ErrorOut, RecordingOut
from workstation.recording import RecordingBusyError, RecordingError, RecordingInfo, RecordingStorageError
from workstation.recording import manager as rec_files

_MEDIA = {
    rec_files.MCAP: "application/octet-stream",
    rec_files.CSV: "text/csv",
    rec_files.VISER: "application/octet-stream",
    rec_files.HTML: "text/html",
}


#: The 507 answer of the routes that write files.
_NO_STORAGE: dict[int | str, dict[str, Any]] = {
    507: {"model": ErrorOut, "description": "the recordings disk cannot take the file (full or not writable)"}
}


def _storage(exc: RecordingStorageError) -> ApiError:
    return ApiError(507, "insufficient_storage", str(exc))


def rec_out(info: RecordingInfo) -> RecordingOut:
    """A recording as the API shows it, with its download and replay URLs."""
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


def router(ctx: ApiContext) -> APIRouter:
    recs = ctx.recordings
    r = api_router()

    def _rec(rec_id: str) -> RecordingInfo:
        info = recs.get(rec_id)
        if info is None:
            detail = f"no recording with id {rec_id} (ids come from POST /recordings)"
            raise ApiError(404, "not_found", detail, "path.rec_id")
        return info

    @r.post(
        "/recordings",
        response_model=RecordingOut,
        status_code=201,
        tags=["recordings"],
        responses=error_responses(409, 422) | _NO_STORAGE,
    )
    def start_recording(cid: Client) -> RecordingOut:
        """Start recording telemetry (MCAP) and the 3D scene (``.viser``); 409 while one runs, 507
        if the disk cannot take it."""
        try:
            return rec_out(recs.start(started_by=cid))
        except RecordingBusyError as exc:
            raise ApiError(409, "conflict", str(exc)) from None
        except RecordingStorageError as exc:
            raise _storage(exc) from None

    @r.get("/recordings", response_model=list[RecordingOut], tags=["recordings"])
    def list_recordings() -> list[RecordingOut]:
        """Recordings (running and on disk), newest first."""
        return [rec_out(i) for i in recs.list()]

    @r.get(
        "/recordings/{rec_id}", response_model=RecordingOut, tags=["recordings"], responses=error_responses(404, 422)
    )
    def get_recording(rec_id: RecId) -> RecordingOut:
        """One recording: state, elapsed time, frames, sizes, downloads."""
        return rec_out(_rec(rec_id))

    @r.post(
        "/recordings/{rec_id}/stop",
        response_model=RecordingOut,
        tags=["recordings"],
        responses=error_responses(404, 422) | _NO_STORAGE,
    )
    def stop_recording(rec_id: RecId) -> RecordingOut:
        """Stop a recording (writes the MCAP's summary and the ``.viser``); a finished one is returned
        as is. 507 if ``recording.json`` cannot be written (the recording is kept: stop it again)."""
        _rec(rec_id)
        try:
            return rec_out(recs.stop(rec_id))
        except KeyError:
            raise ApiError(404, "not_found", f"no recording with id {rec_id}", "path.rec_id") from None
        except RecordingStorageError as exc:
            raise _storage(exc) from None

    def _download_auth(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
        token: Annotated[
            str | None, Query(max_length=256, description="the API token, for links (instead of the header)")
        ] = None,
    ) -> None:
        given = credentials.credentials if credentials is not None else None
        if not (ctx.token_ok(given) or ctx.token_ok(token)):
            raise ApiError(401, "unauthorized", "missing or wrong token (Authorization: Bearer <token> or ?token=)")

    dl = APIRouter(prefix=API_PREFIX, dependencies=[Depends(_download_auth)], responses=error_responses(401, 422))

    @dl.get(
        "/recordings/{rec_id}/files/{name}",
        tags=["recordings"],
        response_class=FileResponse,
        responses={
            200: {
                "description": "the file",
                "content": {"application/octet-stream": {}, "text/csv": {}, "text/html": {}},
            },
            **error_responses(404, 409, 422),
            **_NO_STORAGE,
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
        except RecordingStorageError as exc:
            raise _storage(exc) from None
        except (RecordingError, OSError) as exc:  # e.g. an unreadable MCAP: say so, never a 500
            raise ApiError(409, "conflict", f"recording {rec_id}: cannot make {name}: {exc}") from None
        return FileResponse(path, media_type=_MEDIA[name], filename=f"{rec_id}-{name}")

    out = APIRouter()  # the token-only routes and the downloads, whose token may be a query parameter
    out.include_router(r)
    out.include_router(dl)
    return out
