"""Scene recordings (``.viser``) through viser's own serializer.

``ViserServer.get_scene_serializer()`` registers a ``StateSerializer`` that keeps every scene
message the server sends from then on (GUI messages are filtered out), after a snapshot of the
current scene. The recording's clock only moves with ``insert_sleep``: ``SceneRecorder`` runs a
clock thread that advances it by the wall time elapsed, every ``1 / clock_hz`` s, so each
message is stamped with the time of the last tick (≤ 1 / ``clock_hz`` late). ``serialize()``
gives the zstd-compressed bytes of a ``.viser`` file, which viser's client plays with
``?playbackPath=<url>`` or from embedded data (``export.replay_html``).

The serializer holds the recording in memory until it is serialized (about 0.1–0.3 MB per
second of the workstation's scene at 30 Hz); ``max_s`` stops the clock (and so the growth of
the recording's duration) after that long.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any


class SceneRecorder:
    """Records a live viser server's scene to a ``.viser`` file.

    Args:
        server: the ``viser.ViserServer``.
        path: the ``.viser`` file written by ``stop``.
        clock_hz: rate of the recording clock's ticks [Hz] (the scene updates at ≤ 60 Hz).
        max_s: longest recording [s]; the clock stops after that (messages then pile up at the end).
    """

    def __init__(self, server: Any, path: str | Path, clock_hz: float = 30.0, max_s: float = 1800.0) -> None:
        self.server = server
        self.path = Path(path)
        self.clock_s = 1.0 / clock_hz
        self.max_s = max_s
        self._ser: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.duration_s = 0.0
        self.size_bytes = 0

    def start(self) -> None:
        if self._ser is not None:
            return
        self._ser = self.server.get_scene_serializer()
        self._stop.clear()
        self._thread = threading.Thread(target=self._clock, name="scene-recorder-clock", daemon=True)
        self._thread.start()

    def _clock(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.clock_s) and self.duration_s < self.max_s:
            now = time.monotonic()
            self._ser.insert_sleep(now - last)
            self.duration_s += now - last
            last = now

    def stop(self) -> int:
        """Stop, serialize and write the ``.viser`` file; returns its size [bytes]."""
        if self._ser is None:
            return self.size_bytes
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        data = self._ser.serialize()
        self._ser = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_bytes(data)
        self.size_bytes = len(data)
        return self.size_bytes
