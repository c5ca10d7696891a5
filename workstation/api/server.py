"""Run the API app with uvicorn on a thread of the current process (``workstation serve``, tests)."""

from __future__ import annotations

import threading
import time

import uvicorn
from fastapi import FastAPI


class ApiServer:
    """A programmatic ``uvicorn.Server`` on its own thread.

    Args:
        app: the ASGI app (``create_app``).
        host: address to bind (127.0.0.1 unless configured otherwise).
        port: port to bind (0 = a free one; ``port`` tells which after ``start``).
    """

    def __init__(self, app: FastAPI, host: str = "127.0.0.1", port: int = 8000) -> None:
        config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="on")
        self.host = host
        self._port = port
        self.server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The bound port (the real one when started with port 0)."""
        servers = getattr(self.server, "servers", None) or []
        for srv in servers:
            for sock in srv.sockets:
                return int(sock.getsockname()[1])
        return self._port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def start(self, timeout_s: float = 10.0) -> None:
        """Start serving; returns once the socket listens. Raises ``OSError`` if it cannot bind."""
        self._thread = threading.Thread(target=self.server.run, name="api-server", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + timeout_s
        while not self.server.started:
            if not self._thread.is_alive():
                raise OSError(f"the API server could not start on {self.host}:{self._port}")
            if time.monotonic() > t_end:
                raise OSError(f"the API server did not start on {self.host}:{self._port} within {timeout_s} s")
            time.sleep(0.01)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask uvicorn to exit (open WebSockets are closed) and wait for the thread (idempotent)."""
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self.server.force_exit = True
                self._thread.join(timeout_s)
            self._thread = None
