"""A live API for the tests: a real ``ControlService`` loop and uvicorn on a free loopback port.

One service + server per test module (docking is cached per process, so only the first pays
the IK). ``Live.call`` speaks HTTP over the socket with the standard library only.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from workstation.api.app import create_app
from workstation.api.server import ApiServer
from workstation.service.control_service import ControlService

TOKEN = "test-token-0123456789abcdef"
LEASE_TIMEOUT_S = 1.5


@dataclass
class Reply:
    status: int
    body: Any
    headers: dict[str, str]


@dataclass
class Live:
    service: ControlService
    server: ApiServer

    @property
    def url(self) -> str:
        return self.server.url

    def call(
        self,
        method: str,
        path: str,
        body: Any = None,
        *,
        raw: str | None = None,
        token: str | None = TOKEN,
        client: str | None = None,
    ) -> Reply:
        """``method`` on ``/api/v1{path}`` (the page, static files and docs as they are).

        ``raw`` sends that text as the JSON body (e.g. NaN, which ``json.dumps`` would also write).
        """
        import urllib.error
        import urllib.request

        data = raw.encode() if raw is not None else (None if body is None else json.dumps(body).encode())
        headers = {"Content-Type": "application/json"}
        if token is not None:
            headers["Authorization"] = f"Bearer {token}"
        if client is not None:
            headers["X-Client-Id"] = client
        bare = path == "/" or path.startswith(("/static/", "/openapi", "/docs"))
        url = self.url + ("" if bare else "/api/v1") + path
        req = urllib.request.Request(url, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=30) as resp:
                text = resp.read().decode()
                status, hdrs = resp.status, dict(resp.headers)
        except urllib.error.HTTPError as exc:
            text = exc.read().decode()
            status, hdrs = exc.code, dict(exc.headers)
        try:
            parsed: Any = json.loads(text)
        except ValueError:
            parsed = text
        return Reply(status, parsed, hdrs)

    def reset(self) -> None:
        """Back to a neutral state: no holder, e-stop clear, motion disabled."""
        svc = self.service
        if svc.holder is not None:
            svc.client_disconnected(svc.holder)
        svc.take_control("test-reset")
        svc.reset_estop("test-reset")
        svc.release_control("test-reset")


def start_live(lease_timeout_s: float = LEASE_TIMEOUT_S) -> Live:
    svc = ControlService(rate_hz=125.0)
    svc.start()
    server = ApiServer(create_app(svc, TOKEN, lease_timeout_s=lease_timeout_s, scene_port=8080), "127.0.0.1", 0)
    server.start()
    return Live(svc, server)


def serve_live() -> Iterator[Live]:
    """A live service + API server for one module's fixture; stopped afterwards."""
    lv = start_live()
    try:
        yield lv
    finally:
        lv.server.stop()
        lv.service.stop()


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    yield from serve_live()


@pytest.fixture
def api(live: Live) -> Iterator[Live]:
    """The module's live API, reset before and after the test."""
    live.reset()
    yield live
    live.reset()
