"""``workstation serve``: the control service and the viser scene, until Ctrl-C.

Starts the loop thread (rate ``--rate``), the viser server on ``--host:--port`` and the scene
update thread; prints the URL. SIGINT/SIGTERM stop the threads, close the server and exit 0.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from types import FrameType

from workstation.service.control_service import ControlService


@dataclass
class Workstation:
    """A running workstation: service + viser server + scene viewer."""

    service: ControlService
    server: object
    viewer: object

    @property
    def port(self) -> int:
        return int(self.server.get_port())  # type: ignore[attr-defined]

    def close(self) -> None:
        """Stop the scene thread, the control loop and the server (idempotent)."""
        self.viewer.stop()  # type: ignore[attr-defined]
        self.service.stop()
        self.server.stop()  # type: ignore[attr-defined]


def start_workstation(
    host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 125.0, scene_hz: float = 30.0
) -> Workstation:
    """Dock, start the loop, open the viser server and the scene (returns when all run)."""
    import viser

    from workstation.scene.viewer import SceneViewer

    service = ControlService(rate_hz=rate_hz)
    service.start()
    server = viser.ViserServer(host=host, port=port, label="SDM workstation", verbose=False)
    viewer = SceneViewer(server, service, scene_hz=scene_hz)
    viewer.start()
    return Workstation(service, server, viewer)


def main_serve(host: str, port: int, rate_hz: float) -> int:
    """CLI entry: run until SIGINT/SIGTERM; exit 0 after a clean shutdown."""
    t0 = time.perf_counter()
    try:
        ws = start_workstation(host, port, rate_hz)
    except OSError as exc:
        print(f"error: cannot serve on {host}:{port}: {exc}", file=sys.stderr)
        return 2
    print(
        f"SDM workstation ready in {time.perf_counter() - t0:.1f} s: open http://{host}:{ws.port} "
        f"(control loop {rate_hz:g} Hz; Ctrl-C to quit)",
        flush=True,
    )
    done = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    while not done.wait(0.2):
        pass
    print("shutting down…", flush=True)
    ws.close()
    print("stopped.", flush=True)
    return 0
