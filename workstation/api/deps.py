"""The API's request dependencies: the bearer token check and the caller's lease id.

A REST client is its token plus an optional ``X-Client-Id`` header: its lease id is ``rest``
(no header) or ``rest:<X-Client-Id>``. ``api_router()`` is a router under ``/api/v1`` whose
routes all need the token.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from workstation.api.context import ApiContext
from workstation.api.errors import ApiError, error_responses
from workstation.recording import ID_PATTERN

API_PREFIX = "/api/v1"
CLIENT_ID_PATTERN = r"^[A-Za-z0-9_.\-]{1,64}$"

bearer = HTTPBearer(auto_error=False, description="the workstation's API token")


def client_id(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    x_client_id: Annotated[
        str | None,
        Header(
            alias="X-Client-Id",
            pattern=CLIENT_ID_PATTERN,
            description="optional name of this REST client (its lease id is rest:<name>)",
        ),
    ] = None,
) -> Iterator[str]:
    """The caller's lease id after checking its token (401 otherwise); the request (from its
    start to its end, e.g. a docking that takes seconds) counts as the client's activity."""
    api: ApiContext = request.app.state.api
    if credentials is None or not api.token_ok(credentials.credentials):
        raise ApiError(401, "unauthorized", "missing or wrong bearer token (Authorization: Bearer <token>)")
    cid = "rest" if x_client_id is None else f"rest:{x_client_id}"
    api.expire_lease()
    api.begin(cid)
    try:
        yield cid
    finally:
        api.end(cid)


#: The caller's lease id (a route parameter; checks the token).
Client = Annotated[str, Depends(client_id)]
RecId = Annotated[str, Path(pattern=ID_PATTERN, description="id from POST /recordings (YYYYmmdd-HHMMSS[-n])")]


def api_router() -> APIRouter:
    """A router under ``/api/v1`` whose routes need the token (401, 422 documented)."""
    return APIRouter(prefix=API_PREFIX, dependencies=[Depends(client_id)], responses=error_responses(401, 422))
