"""The API's request dependencies: the bearer token check and who the caller is to the service.

A caller that holds a REST lease sends its ``lease_id`` (from ``POST /control``) as ``X-Lease-Id``
and acts as the holder (``rest#N`` or ``rest:<X-Client-Id>#N``); any other caller is ``rest`` or
``rest:<X-Client-Id>``, which never holds control. Only the holder's commands (not its reads)
count as its activity for the lease timeout. ``api_router()`` is a router under ``/api/v1`` whose
routes all need the token.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from workstation.api.context import ApiContext, caller_name
from workstation.api.errors import ApiError, error_responses
from workstation.recording import ID_PATTERN

API_PREFIX = "/api/v1"
CLIENT_ID_PATTERN = r"^[A-Za-z0-9_.\-]{1,64}$"
LEASE_ID_PATTERN = r"^[A-Za-z0-9_\-]{8,64}$"
#: Methods that only read: never anyone's activity or heartbeat.
READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

bearer = HTTPBearer(auto_error=False, description="the workstation's API token")


def client_id(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    x_client_id: Annotated[
        str | None,
        Header(
            alias="X-Client-Id",
            pattern=CLIENT_ID_PATTERN,
            description="optional name of this REST client, shown in the holder's name (rest:<name>#N)",
        ),
    ] = None,
    x_lease_id: Annotated[
        str | None,
        Header(
            alias="X-Lease-Id",
            pattern=LEASE_ID_PATTERN,
            description="the lease_id of POST /control: the holder's commands carry it",
        ),
    ] = None,
) -> Iterator[str]:
    """The caller's id in the service after checking its token (401 otherwise): the holder name of
    its ``X-Lease-Id``, else ``rest[:<X-Client-Id>]``. A holder's command (from its start to its
    end, e.g. a docking that takes seconds) counts as its activity; reads never do."""
    api: ApiContext = request.app.state.api
    if credentials is None or not api.token_ok(credentials.credentials):
        raise ApiError(401, "unauthorized", "missing or wrong bearer token (Authorization: Bearer <token>)")
    api.expire_lease()
    holder_name = api.lease_holder_name(x_lease_id)
    cid = holder_name or caller_name(x_client_id)
    active = holder_name is not None and request.method not in READ_METHODS
    if active:
        api.begin(cid)
    try:
        yield cid
    finally:
        if active:
            api.end(cid)


#: The caller's lease id (a route parameter; checks the token).
Client = Annotated[str, Depends(client_id)]
RecId = Annotated[str, Path(pattern=ID_PATTERN, description="id from POST /recordings (YYYYmmdd-HHMMSS[-n])")]


def api_router() -> APIRouter:
    """A router under ``/api/v1`` whose routes need the token (401, 422 documented)."""
    return APIRouter(prefix=API_PREFIX, dependencies=[Depends(client_id)], responses=error_responses(401, 422))
