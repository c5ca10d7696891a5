"""The 3D page's port on real sockets: WebSocket handshakes from any Origin but the workstation's
own (or ``--allow-origin``) get 403; a page's websocket is authorized only with the token; a
connection straight to viser's internal port (past the front) is closed before it sees anything;
the page is served with the access script."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from typing import Any

import pytest
import viser
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.support.net import free_port
from tests.support.wait import wait_until
from workstation.scene.front import HEARTBEAT_PATH

EXTRA = "http://192.0.2.7:8080"
SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def ws() -> Iterator[Any]:
    from workstation.app.serve import start_workstation

    w = start_workstation(port=free_port(), rate_hz=125.0, allow_origins=(EXTRA,))
    yield w
    w.close()


def _handshake(port: int, origin: str | None, path: str = "/") -> str:
    """The status line of a raw WebSocket handshake on ``path`` with ``origin`` (None: no Origin)."""
    lines = [
        f"GET {path} HTTP/1.1",
        f"Host: 127.0.0.1:{port}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: {SUBPROTOCOL}",
    ]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            chunk = s.recv(4096)
            if not chunk:
                break
            reply += chunk
    return reply.split(b"\r\n", 1)[0].decode()


@pytest.mark.parametrize(
    "origin",
    [
        "http://evil.example",
        "http://evil.example:8080",
        "https://127.0.0.1",
        "http://127.0.0.1:1",
        "null",
        None,
    ],
)
@pytest.mark.parametrize("path", ["/", HEARTBEAT_PATH + "?session=" + "a" * 32])
def test_a_foreign_origin_gets_403(ws: Any, origin: str | None, path: str) -> None:
    refused = ws.access.front.refused_origins
    assert _handshake(ws.port, origin, path) == "HTTP/1.1 403 Forbidden"
    assert ws.access.front.refused_origins == refused + 1


@pytest.mark.parametrize(
    "origin", ["http://127.0.0.1:{port}", "http://localhost:{port}", "HTTP://LocalHost:{port}", EXTRA]
)
def test_the_workstations_own_origins_and_allowed_ones_are_accepted(ws: Any, origin: str) -> None:
    assert _handshake(ws.port, origin.format(port=ws.port)) == "HTTP/1.1 101 Switching Protocols"


def test_the_page_is_authorized_only_with_the_token(ws: Any) -> None:
    own = f"http://127.0.0.1:{ws.port}"
    grants = {}
    for name, token in (("right", ws.token), ("wrong", "x" * 43), ("none", None)):
        session = f"{len(grants):032x}"
        query = f"sdm_session={session}" + (f"&sdm_token={token}" if token else "")
        with connect(f"ws://127.0.0.1:{ws.port}/?{query}", origin=own, subprotocols=[SUBPROTOCOL], max_size=None) as c:
            c.recv(timeout=10)  # viser's first messages: the connection is through
            wait_until(lambda s=session: ws.viewer.client_of_session(s) is not None, 10, "the viser client")
            cid = ws.viewer.client_of_session(session)
            grants[name] = ws.access.grant(cid).authorized
    assert grants == {"right": True, "wrong": False, "none": False}


def test_viser_behind_the_front_refuses_direct_connections(ws: Any) -> None:
    internal = ws.server.get_port()
    assert internal != ws.port
    with (
        connect(f"ws://127.0.0.1:{internal}/", subprotocols=[SUBPROTOCOL]) as c,
        pytest.raises(ConnectionClosed) as closed,
    ):
        c.recv(timeout=10)  # closed before viser sent anything
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    with pytest.raises(InvalidStatus):  # and it is only on loopback: the front is the way in
        connect(f"ws://127.0.0.1:{ws.port}/nothing", origin=f"http://127.0.0.1:{ws.port}")


def test_the_page_carries_the_access_script_and_no_token(ws: Any) -> None:
    import urllib.request

    with urllib.request.urlopen(ws.url, timeout=10) as resp:
        html = resp.read().decode()
    head = html[: html.index("</head>")]
    assert head.index("sessionStorage") < head.index("<script data-p=")  # ours runs before viser's
    assert "set_server" in head and "/sdm/heartbeat" in head
    assert ws.token not in html
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(ws.url + "index.js", timeout=10)
    assert err.value.code == 404
