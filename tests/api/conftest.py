"""A live API for the tests: a real ``ControlService`` loop and uvicorn on a free loopback port.

One service + server per test module (docking is cached per process, so only the first pays
the IK). ``Live.call`` speaks HTTP over the socket with the standard library only; it keeps the
``lease_id`` each client label got from ``POST /control`` and sends it as ``X-Lease-Id``.
``Live.keep_alive`` sends the holder's heartbeats from a thread (the deadman wants one every 0.5 s).
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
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
    #: The lease id each client label holds (from POST /control), sent as X-Lease-Id.
    leases: dict[str | None, str] = field(default_factory=dict)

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
        lease: str | None = None,
    ) -> Reply:
        """``method`` on ``/api/v1{path}`` (the page, static files and docs as they are).

        ``raw`` sends that text as the JSON body (e.g. NaN, which ``json.dumps`` would also write).
        ``client`` is the X-Client-Id label; ``lease`` the X-Lease-Id (default: the one this label
        got from POST /control, remembered here).
        """
        import urllib.error
        import urllib.request

        data = raw.encode() if raw is not None else (None if body is None else json.dumps(body).encode())
        headers = {"Content-Type": "application/json"}
        if token is not None:
            headers["Authorization"] = f"Bearer {token}"
        if client is not None:
            headers["X-Client-Id"] = client
        lease = lease if lease is not None else self.leases.get(client)
        if lease is not None:
            headers["X-Lease-Id"] = lease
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
        if path == "/control" and method == "POST" and status == 200 and parsed.get("lease_id"):
            self.leases[client] = parsed["lease_id"]
        return Reply(status, parsed, hdrs)

    @contextlib.contextmanager
    def keep_alive(self, client: str | None, every_s: float = 0.15) -> Iterator[None]:
        """POST /control/heartbeat as ``client`` every ``every_s`` while the block runs."""
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(every_s):
                self.call("POST", "/control/heartbeat", client=client)

        thread = threading.Thread(target=beat, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(5.0)

    def reset(self) -> None:
        """Back to a neutral state: no holder, e-stop clear, motion disabled."""
        self.leases.clear()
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
