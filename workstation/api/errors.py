"""The API's error answers: ``ApiError`` and the handlers that turn exceptions into ``ErrorOut``.

Validation errors → 422 naming the first bad field; the caller not holding the lease → 409 naming
the holder; other refusals of the service → 409; unknown paths and methods → their HTTP status;
a 401 carries ``WWW-Authenticate: Bearer``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from workstation.api.schemas import ErrorOut
from workstation.service import ControlPort, NotHolderError, ServiceError

#: Validation errors listed in one 422 message.
ERRORS_LISTED = 5


class ApiError(Exception):
    """An error answer: HTTP status, short code, message naming the field, holder (409)."""

    def __init__(
        self, status: int, error: str, detail: str, field: str | None = None, holder: str | None = None
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.body = ErrorOut(error=error, detail=detail, field=field, holder=holder)


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` entries of these error statuses (all ``ErrorOut``)."""
    text = {
        401: "missing or wrong bearer token",
        404: "no such path or recording id (or that file of the recording does not exist)",
        409: "the caller does not hold the control lease (the holder is named), or the state forbids it",
        422: "invalid input; the message names the field",
    }
    return {c: {"model": ErrorOut, "description": text[c]} for c in codes}


def _loc(loc: Sequence[int | str]) -> str:
    """A pydantic error location as a field path: ``body.points_m[3]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def add_error_handlers(app: FastAPI, service: ControlPort) -> None:
    """Answer ``ApiError``, validation, HTTP and service errors with an ``ErrorOut`` body."""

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
        parts = [f"{_loc(e.get('loc', ()))}: {e.get('msg', 'invalid')}" for e in errors[:ERRORS_LISTED]]
        if len(errors) > ERRORS_LISTED:
            parts.append(f"(+{len(errors) - ERRORS_LISTED} more)")
        first = _loc(errors[0].get("loc", ())) if errors else None
        body = ErrorOut(error="invalid", detail="; ".join(parts) or "invalid request", field=first)
        return JSONResponse(body.model_dump(), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        body = ErrorOut(error="not_found" if exc.status_code == 404 else "http", detail=str(exc.detail))
        return JSONResponse(body.model_dump(), status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(NotHolderError)
    async def _service_not_holder(request: Request, exc: NotHolderError) -> JSONResponse:
        body = ErrorOut(error="not_holder", detail=str(exc), holder=service.holder)
        return JSONResponse(body.model_dump(), status_code=409)

    @app.exception_handler(ServiceError)
    async def _service_conflict(request: Request, exc: ServiceError) -> JSONResponse:
        body = ErrorOut(error="conflict", detail=str(exc), holder=service.holder)
        return JSONResponse(body.model_dump(), status_code=409)
