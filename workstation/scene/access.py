"""Who may do what in the 3D page: each browser client's ``Grant`` (token or view only), and the
pages' heartbeats handed to the control service for the holder.

``SceneAccess`` puts the ``front.SceneFront`` on the public port in front of the (internal) viser
server, learns each viser client's grant when it connects (``viser_compat.guard_connections``:
a connection that did not come through the front is closed) and forwards the heartbeats of the
control holder's page to ``ControlPort.heartbeat`` from a thread of its own (a pipe call must
never stall the front's event loop); when the holder's page's heartbeat channel closes (the page
closed or its network went), that thread disables motion at once instead of waiting for the
deadman; jog commands on the same channel go to the ``on_jog`` handler
only from pages whose viser connection carried the token. Everything a client may do is decided here, on the server.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import viser

from workstation.scene.client import client_name
from workstation.scene.front import CONN_KEY, VIEW_ONLY, Grant, SceneFront, scene_page
from workstation.scene.viser_compat import guard_connections
from workstation.service import ControlPort, ServiceError


def viser_index() -> Path:
    """viser's built client page (from the installed package)."""
    return Path(viser.__file__).parent / "client" / "build" / "index.html"


class SceneAccess:
    """The public port of the scene and the rights of its clients.

    Args:
        server: the viser server (on an internal loopback port).
        service: the control service (heartbeats of the holder's page go to it).
        token: the workstation's token.
        host, port: where browsers connect (port 0: any free one).
        allow_origins: more origins allowed to open the page's websockets (``--allow-origin``).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        service: ControlPort,
        token: str,
        host: str = "127.0.0.1",
        port: int = 8080,
        allow_origins: Iterable[str] = (),
    ) -> None:
        self.service = service
        self._grants: dict[int, Grant] = {}
        self._lock = threading.Lock()
        self._beats: set[str] = set()
        self._gone: set[str] = set()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.front = SceneFront(
            host,
            port,
            server.get_port(),
            token,
            scene_page(viser_index()),
            self._on_beat,
            allow_origins,
            self._jog,
            self._on_gone,
        )
        #: ``on_jog(client_id, (right, up, forward))`` for the jog commands of authorized pages.
        self.on_jog: Callable[[int, tuple[float, float, float]], None] | None = None
        guard_connections(server, self._admit)
        self._forwarder = threading.Thread(target=self._forward, name="scene-heartbeats", daemon=True)

    @property
    def port(self) -> int:
        """The public port (bound)."""
        return self.front.port

    def start(self) -> None:
        """Bind the public port and start forwarding heartbeats; ``OSError`` if the port is taken."""
        self.front.start()
        self._forwarder.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self.front.stop()
        if self._forwarder.is_alive():
            self._forwarder.join(2.0)

    # ---------------------------------------------------------------- grants ------------------
    def _admit(self, client_id: int, path: str) -> bool:
        """A viser connection opens (viser's event loop): its grant, or refused if not relayed."""
        key = parse_qs(urlsplit(path).query).get(CONN_KEY, [""])[0]
        grant = self.front.claim(key) if key else None
        if grant is None:
            return False
        with self._lock:
            self._grants[client_id] = grant
        return True

    def grant(self, client_id: int) -> Grant:
        """What ``client_id`` may do (view only if unknown)."""
        with self._lock:
            return self._grants.get(client_id, VIEW_ONLY)

    def client_of_session(self, session: str) -> int | None:
        """The live viser client of a page's session id (the newest, after a reconnect)."""
        with self._lock:
            ids = [cid for cid, g in self._grants.items() if g.session == session]
        return max(ids) if ids else None

    def forget(self, client_id: int) -> None:
        """The client went away."""
        with self._lock:
            self._grants.pop(client_id, None)

    # ---------------------------------------------------------------- heartbeats --------------
    def _on_beat(self, session: str) -> None:
        with self._lock:
            self._beats.add(session)
        self._wake.set()

    def _on_gone(self, session: str) -> None:
        with self._lock:
            self._gone.add(session)
        self._wake.set()

    def _jog(self, session: str, command: tuple[float, float, float]) -> None:
        """A page's jog command (the front's event loop): to ``on_jog`` if the page's client carried the token."""
        handler = self.on_jog
        if handler is None:
            return
        with self._lock:
            ids = [cid for cid, g in self._grants.items() if g.session == session and g.authorized]
        if ids:
            handler(max(ids), command)

    def _forward(self) -> None:
        """Forward the holder's page's heartbeats (coalesced) to the service; disable motion when
        the holder's page's heartbeat channel closed."""
        while not self._stop.is_set():
            self._wake.wait(0.25)
            self._wake.clear()
            with self._lock:
                sessions, self._beats = self._beats, set()
                gone, self._gone = self._gone, set()
                beating = [cid for cid, g in self._grants.items() if g.authorized and g.session in sessions]
                silent = [cid for cid, g in self._grants.items() if g.authorized and g.session in gone]
            holder = self.service.holder
            for cid in silent:
                if client_name(cid) == holder:
                    with contextlib.suppress(ServiceError):  # lost the lease meanwhile: nothing moves for it
                        self.service.disable(holder, f"the heartbeat channel of {holder}'s page closed")
            for cid in beating:
                if client_name(cid) == holder:
                    with contextlib.suppress(ServiceError):  # lost the lease meanwhile: nothing to keep
                        self.service.heartbeat(holder)
