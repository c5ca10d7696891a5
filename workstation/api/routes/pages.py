"""The browser pages (not in the OpenAPI schema): the landing page, a recording's replay page,
viser's built client, and the static files of ``web_static/``."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from workstation.api.context import ApiContext
from workstation.api.deps import RecId
from workstation.api.errors import ApiError

WEB_STATIC = Path(__file__).resolve().parents[3] / "web_static"


def router(ctx: ApiContext) -> APIRouter:
    r = APIRouter()

    @r.get("/", include_in_schema=False)
    def landing() -> FileResponse:
        return FileResponse(WEB_STATIC / "index.html", media_type="text/html")

    @r.get("/recordings/{rec_id}", include_in_schema=False)
    def replay_page(rec_id: RecId) -> FileResponse:
        """The replay page of a recording (stable URL; the page asks for the token)."""
        if ctx.recordings.get(rec_id) is None:
            raise ApiError(404, "not_found", f"no recording with id {rec_id}", "path.rec_id")
        return FileResponse(WEB_STATIC / "replay.html", media_type="text/html")

    @r.get("/viser-client/", include_in_schema=False)
    def viser_client() -> FileResponse:
        """viser's own built client (from the installed package): plays ``?playbackPath=<url>``."""
        import viser

        return FileResponse(Path(viser.__file__).parent / "client" / "build" / "index.html", media_type="text/html")

    return r


def mount_static(app: FastAPI) -> None:
    """Serve ``web_static/`` at ``/static`` (if the folder exists)."""
    if WEB_STATIC.is_dir():
        app.mount("/static", StaticFiles(directory=WEB_STATIC), name="static")
