"""The two places the scene reaches into viser's internals, kept here (viser is pinned to
``VISER_VERSION`` in pyproject.toml for them; tests/scene/test_viser_compat.py fails loudly if
they move).

- ``guard_connections``: viser's websocket server (``ViserServer._websock_server``, a
  ``viser.infra.WebsockServer``) keeps each client's raw ``websockets`` connection in
  ``_live_connections[client_id]``; its ``request.path`` is the URL the front relayed. Our check
  runs as one of that server's connect callbacks, before viser sends the client anything.
- the page side (``web_static/scene_access.js``) relies on viser's client telling its websocket
  worker the server URL as ``postMessage({type: "set_server", server})``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

#: The viser release these internals are known in.
VISER_VERSION = "1.1.1"
#: Close code for a connection that did not come through the front (policy violation).
REFUSED = 1008


def guard_connections(server: viser.ViserServer, admit: Callable[[int, str], bool]) -> None:
    """Call ``admit(client_id, request path)`` for each websocket viser accepts, before viser sends it
    anything (on viser's event loop: must not block); a connection not admitted is closed."""
    ws_server: Any = server._websock_server
    live: dict[int, Any] = ws_server._live_connections

    async def check(conn: Any) -> None:
        raw = live.get(conn.client_id)
        request = getattr(raw, "request", None)
        path = str(getattr(request, "path", "") or "")
        if not admit(conn.client_id, path) and raw is not None:
            await raw.close(REFUSED, "connect through the workstation's page")

    ws_server.on_client_connect(check)
