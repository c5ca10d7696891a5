"""The 3D page's front door: a server of ours on the workstation's public port, viser behind it.

Browsers talk only to ``SceneFront`` (``websockets`` on asyncio, its own thread); viser listens on
an internal loopback port. The front
- serves the page: viser's client with the access script (``web_static/scene_access.js``) inlined;
- refuses every WebSocket handshake whose ``Origin`` is not the workstation's own (or allowed by
  ``--allow-origin``) with 403, so another site open in the operator's browser cannot connect;
- relays viser's WebSocket message by message, after reading the page's session id and token from
  its URL: the upstream request carries only a one-time key, which the scene ``claim``s at
  connect to learn the client's ``Grant``;
- takes the page's heartbeats on ``/sdm/heartbeat`` and hands them to ``on_beat(session)``, and the
  page's jog commands on the same channel (``{"jog": [r, u, f]}``) to ``on_jog(session, command)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import http
import json
import math
import re
import secrets
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import websockets
from websockets.asyncio.client import connect
from websockets.asyncio.connection import Connection
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

#: The access script inlined into the page.
ACCESS_SCRIPT = Path(__file__).resolve().parents[2] / "web_static" / "scene_access.js"
#: The page's own heartbeat channel.
HEARTBEAT_PATH = "/sdm/heartbeat"
#: Query key of the one-time key on the upstream (viser) request.
CONN_KEY = "sdm_conn"
#: The largest message relayed (viser's own limit: 50 MB).
MAX_MESSAGE_BYTES = 50 * 1024 * 1024
_SESSION = re.compile(r"^[0-9a-f]{32}$")
_LOOPBACK = ("127.0.0.1", "localhost", "[::1]")


@dataclass(frozen=True)
class Grant:
    """What one page's viser connection may do: ``authorized`` (it carried the token) or view only;
    ``session``: the page's random id (its heartbeats carry it; '' if none)."""

    authorized: bool
    session: str


VIEW_ONLY = Grant(False, "")


def normalize_origin(text: str) -> str:
    """``scheme://host[:port]`` in the form browsers send it (lower case, no default port);
    ``ValueError`` with a one-line reason otherwise."""
    parts = urlsplit(text.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/"):
        raise ValueError(f"{text!r} is not an origin (scheme://host[:port], e.g. http://192.168.1.5:8080)")
    if parts.query or parts.fragment or parts.username or parts.password:
        raise ValueError(f"{text!r} is not an origin (scheme://host[:port], e.g. http://192.168.1.5:8080)")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{text!r} has no valid port") from None
    host = parts.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    default = 80 if parts.scheme == "http" else 443
    return f"{parts.scheme}://{host}" + ("" if port in (None, default) else f":{port}")


def own_origins(host: str, port: int) -> set[str]:
    """The origins of the workstation's page served on ``host:port``: loopback binds (and all
    interfaces, e.g. in a container behind a loopback-published port) answer to the loopback
    names; a specific address to itself."""
    if host in ("", "0.0.0.0", "::", "127.0.0.1", "localhost", "::1"):
        names: tuple[str, ...] = _LOOPBACK
    else:
        names = (f"[{host}]" if ":" in host and not host.startswith("[") else host,)
    return {normalize_origin(f"http://{name}:{port}") for name in names}


def scene_page(viser_index: Path, script: Path = ACCESS_SCRIPT) -> bytes:
    """viser's client page with ``script`` inlined first in its ``<head>`` (before viser's own code)."""
    html = viser_index.read_text(encoding="utf-8")
    if "<head>" not in html:
        raise RuntimeError(f"{viser_index} has no <head>: viser's client page changed")
    tag = "<script>\n" + script.read_text(encoding="utf-8") + "\n</script>"
    return html.replace("<head>", "<head>\n" + tag, 1).encode("utf-8")


class SceneFront:
    """The public server in front of viser (see the module docstring).

    Args:
        host, port: where browsers connect (port 0: any free one; ``port`` is the bound one).
        upstream_port: viser's internal port on 127.0.0.1.
        token: the workstation's token (a page carrying it gets an authorized ``Grant``).
        origins: the extra allowed origins (``--allow-origin``); the workstation's own are added.
        page: the page's HTML (``scene_page``).
        on_beat: called with the session id of each heartbeat (on the front's thread: must be ~µs).
        on_jog: called with the session id and the command of each jog message (same thread).
        on_gone: called with the session id when a page's heartbeat channel closes (same thread).
    """

    def __init__(
        self,
        host: str,
        port: int,
        upstream_port: int,
        token: str,
        page: bytes,
        on_beat: Callable[[str], None],
        origins: Iterable[str] = (),
        on_jog: Callable[[str, tuple[float, float, float]], None] | None = None,
        on_gone: Callable[[str], None] | None = None,
    ) -> None:
        self.host = host
        self.port = port
        self.upstream_port = upstream_port
        self._token = token.encode()
        self._page = page
        self._page_gz = gzip.compress(page, 6)
        self._on_beat = on_beat
        self._on_jog = on_jog
        self._on_gone = on_gone
        self._extra_origins = {normalize_origin(o) for o in origins}
        self.origins: set[str] = set(self._extra_origins)
        self._grants: dict[str, Grant] = {}
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        #: Handshakes refused for their Origin (for the tests and the fault campaign).
        self.refused_origins = 0

    # ---------------------------------------------------------------- life cycle --------------
    def start(self, timeout_s: float = 10.0) -> None:
        """Bind and serve on a thread; ``OSError`` if the port cannot be bound."""
        ready = threading.Event()
        failed: list[BaseException] = []

        async def main() -> None:
            self._stopped = asyncio.Event()
            async with serve(
                self._handler,
                self.host,
                self.port,
                process_request=self._process_request,
                select_subprotocol=lambda _conn, offered: next(iter(offered), None),
                compression=None,
                max_size=MAX_MESSAGE_BYTES,
                server_header=None,
            ) as server:
                self.port = int(server.sockets[0].getsockname()[1])
                self.origins = own_origins(self.host, self.port) | self._extra_origins
                ready.set()
                await self._stopped.wait()

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(main())
            except BaseException as exc:  # noqa: BLE001 - e.g. the port is taken: report to start()
                failed.append(exc)
            finally:
                ready.set()
                loop.close()

        self._thread = threading.Thread(target=run, name="scene-front", daemon=True)
        self._thread.start()
        ready.wait(timeout_s)
        if failed:
            raise failed[0]
        if not ready.is_set():
            raise OSError(f"the scene's front server did not start within {timeout_s:g} s")

    def stop(self) -> None:
        """Close every connection and the server (idempotent)."""
        loop, stopped, thread = self._loop, self._stopped, self._thread
        if loop is not None and stopped is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stopped.set)
        if thread is not None:
            thread.join(5.0)
        self._thread = None

    # ---------------------------------------------------------------- grants ------------------
    def claim(self, key: str) -> Grant | None:
        """The grant of the relayed connection ``key`` (once: a key is good for one connection)."""
        with self._lock:
            return self._grants.pop(key, None)

    def token_ok(self, given: str | None) -> bool:
        return given is not None and secrets.compare_digest(given.encode(), self._token)

    # ---------------------------------------------------------------- HTTP and handshakes ----
    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        path = urlsplit(request.path).path
        if request.headers.get("Upgrade", "").lower() == "websocket":
            origin = request.headers.get("Origin")
            if origin is None or _origin_key(origin) not in self.origins:
                self.refused_origins += 1
                return conn.respond(
                    http.HTTPStatus.FORBIDDEN,
                    f"Origin {origin!r} is not this workstation's ({', '.join(sorted(self.origins))}); "
                    "serve --allow-origin adds one\n",
                )
            return None if path in ("/", HEARTBEAT_PATH) else conn.respond(http.HTTPStatus.NOT_FOUND, "not found\n")
        if path in ("/", "/index.html"):
            gz = "gzip" in request.headers.get("Accept-Encoding", "")
            body = self._page_gz if gz else self._page
            headers = Headers(
                {
                    "Content-Type": "text/html; charset=utf-8",
                    "Content-Length": str(len(body)),
                    "Content-Encoding": "gzip" if gz else "identity",
                    "Cache-Control": "no-store",
                    "Referrer-Policy": "no-referrer",
                }
            )
            return Response(http.HTTPStatus.OK, "OK", headers, body)
        return conn.respond(http.HTTPStatus.NOT_FOUND, "not found\n")

    async def _handler(self, ws: ServerConnection) -> None:
        assert ws.request is not None
        url = urlsplit(ws.request.path)
        query = parse_qs(url.query)
        session = query.get("session" if url.path == HEARTBEAT_PATH else "sdm_session", [""])[0]
        session = session if _SESSION.match(session) else ""
        if url.path == HEARTBEAT_PATH:
            await self._heartbeats(ws, session)
        else:
            await self._relay(ws, Grant(self.token_ok(query.get("sdm_token", [None])[0]), session))

    async def _heartbeats(self, ws: ServerConnection, session: str) -> None:
        """Each message from the page is one heartbeat of its session, or a jog command (JSON)."""
        if not session:
            await ws.close(1008, "heartbeat without a session id")
            return
        try:
            async for message in ws:
                if isinstance(message, str) and message.startswith("{"):
                    command = parse_jog(message)
                    if command is not None and self._on_jog is not None:
                        self._on_jog(session, command)
                else:
                    self._on_beat(session)
        except websockets.ConnectionClosed:
            pass
        finally:
            if self._on_gone is not None:
                self._on_gone(session)

    async def _relay(self, client: ServerConnection, grant: Grant) -> None:
        """Relay ``client`` to viser; viser's request carries a one-time key for ``grant``."""
        key = secrets.token_urlsafe(18)
        with self._lock:
            self._grants[key] = grant
        sub = client.subprotocol
        try:
            async with connect(
                f"ws://127.0.0.1:{self.upstream_port}/?{CONN_KEY}={key}",
                subprotocols=[sub] if sub else None,
                compression=None,
                max_size=MAX_MESSAGE_BYTES,
                ping_interval=None,
                open_timeout=10,
            ) as upstream:
                await asyncio.gather(_pipe(client, upstream), _pipe(upstream, client))
        except (OSError, websockets.InvalidHandshake, TimeoutError):
            await client.close(1011, "the scene server is not reachable")
        finally:
            with self._lock:
                self._grants.pop(key, None)


def parse_jog(message: str) -> tuple[float, float, float] | None:
    """The ``(right, up, forward)`` command of a jog message ``{"jog": [r, u, f]}``, each clipped to
    [−1, 1]; None if the message is not one (it is then dropped)."""
    try:
        value = json.loads(message).get("jog")
        r, u, f = (float(v) for v in value)
    except (ValueError, TypeError, AttributeError):
        return None
    if not all(math.isfinite(v) for v in (r, u, f)):
        return None
    return (max(-1.0, min(1.0, r)), max(-1.0, min(1.0, u)), max(-1.0, min(1.0, f)))


def _origin_key(origin: str) -> str:
    try:
        return normalize_origin(origin)
    except ValueError:
        return ""


async def _pipe(src: Connection, dst: Connection) -> None:
    """Forward ``src``'s messages to ``dst`` as they are; when ``src`` closes, close ``dst`` alike."""
    try:
        async for message in src:
            await dst.send(message)
    except websockets.ConnectionClosed:
        pass
    finally:
        code = src.close_code if src.close_code not in (None, 1005, 1006, 1015) else 1000
        with contextlib.suppress(websockets.ConnectionClosed, OSError):
            await dst.close(code or 1000, src.close_reason or "")
