"""The workstation's viser scene and GUI: one ``SceneGraph`` all browsers see, one ``ClientPanel``
per browser (so the callbacks know who pressed what), the target gizmo and lesion clicks.

Threads: ``SceneViewer`` runs its own update thread at ≤ 60 Hz reading the service's latest
snapshot; it never runs on the control loop's thread and the loop never waits for it. GUI and
scene callbacks run on viser's threads and only post requests to the service; only the control
holder's gizmo drags, clicks and buttons move the robot. See ``docs/scene.md``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np
import viser

from workstation.core import FloatArray, LesionPath, Snapshot
from workstation.core import anatomy as anat
from workstation.scene.client import client_name, holder_or_tell, post
from workstation.scene.graph import SceneGraph
from workstation.scene.panel import ClientPanel
from workstation.service import ControlPort

#: The scene thread does not move the gizmo this long after a client's gizmo event [s].
GIZMO_QUIET_S = 0.5
#: Seconds of history in the live plot and the tip trace.
HISTORY_S = 10.0
#: Scene frames per second the server sends by default: 40, so that every client receives at
#: least 30 even when a frame or two is late.
SCENE_HZ = 40.0


class SceneViewer:
    """The scene and per-client GUI for one ``ControlService``.

    Args:
        server: the viser server.
        service: the control service (read through snapshots, commanded through its API).
        scene_hz: scene update rate (≤ 60 Hz).
        recordings: a ``workstation.recording.manager.RecordingManager`` for the GUI's record /
            stop controls (None: no controls).
        lesion_path: the planned lesion path the panel runs and the scene shows (None: none).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        service: ControlPort,
        scene_hz: float = SCENE_HZ,
        recordings: Any = None,
        lesion_path: LesionPath | None = None,
    ) -> None:
        self.server = server
        self.recordings = recordings
        self.service = service
        self.scene_hz = min(60.0, max(1.0, scene_hz))
        self.lesion_path = lesion_path
        self.frames_sent = 0
        #: The scene thread's last frames: (wall s at wake-up, wake-up lateness s, frame work s).
        self.frame_log: deque[tuple[float, float, float]] = deque(maxlen=8192)
        self._panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        history_len = int(HISTORY_S * self.scene_hz) + 1
        self._history: deque[tuple[float, float, float]] = deque(maxlen=history_len)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rendered = 0
        self._dragging: set[int] = set()
        self._gizmo_pos = np.zeros(3)
        self._gizmo_lock = threading.Lock()
        self._gizmo_event_t = 0.0
        self.graph = SceneGraph(server, service, lesion_path, history_len, self._on_lesion_click, self._on_gizmo)
        self.gizmo = self.graph.gizmo
        self._gizmo_pos = np.array(self.gizmo.position, dtype=float)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ---------------------------------------------------------------- scene -------------------
    def _update_scene(self, snap: Snapshot) -> None:
        self.graph.update(snap)
        target = np.asarray(snap.target_m)
        with self._gizmo_lock:
            quiet = time.monotonic() - self._gizmo_event_t > GIZMO_QUIET_S
            if quiet and not self._dragging and float(np.linalg.norm(target - self._gizmo_pos)) > 1e-6:
                self.gizmo.position = target
                self._gizmo_pos = target.copy()

    def render_frame(self, snap: Snapshot) -> None:
        """Show ``snap`` in the scene without the update thread (headless scene recordings):
        the same scene update as one frame of the thread, the tip trace every third frame."""
        self.graph.add_trace_point(snap.tip_m)
        self._rendered += 1
        with self.server.atomic():
            self._update_scene(snap)
            if self._rendered % 3 == 1:
                self.graph.draw_trace()
        self.server.flush()

    def show_path(self, path: FloatArray, closed: bool) -> None:
        """Replace the path drawn in the scene (waypoints [m], world)."""
        self.graph.show_path(np.asarray(path, dtype=float), closed)

    # ---------------------------------------------------------------- target sources ----------
    @property
    def gizmo_event_t(self) -> float:
        """``time.monotonic()`` of the last gizmo event from any client [s]."""
        return self._gizmo_event_t

    def _on_gizmo(self, ev: Any) -> None:
        """Gizmo drags: the holder's move the target, a viewer's are undone.

        viser runs sync callbacks on a thread pool, so the phases may run out of order; the
        scene thread leaves the gizmo alone while any client drags it or for ``GIZMO_QUIET_S``
        after its last event, so it never overwrites a pose that just arrived.
        """
        with self._gizmo_lock:
            self._gizmo_event_t = time.monotonic()
            if ev.phase == "start" and ev.client_id is not None:
                self._dragging.add(ev.client_id)
            elif ev.phase == "end":
                self._dragging.discard(ev.client_id)
            if not holder_or_tell(self.service, ev.client if ev.phase == "start" else None, ev.client_id):
                if ev.client_id is not None:
                    self.gizmo.position = self.service.snapshot().target_m  # undo a viewer's drag
                    self._gizmo_pos = np.array(self.service.snapshot().target_m)
                return
            if ev.phase == "start":
                return  # the pose arrives with the updates
            pos = np.asarray(self.gizmo.position, dtype=float)
            self._gizmo_pos = pos.copy()
        post(ev.client, lambda cid: self.service.set_target(cid, pos))

    def _on_lesion_click(self, ev: Any) -> None:
        if not holder_or_tell(self.service, ev.client, ev.client_id):
            return
        hit = anat.ray_hit_lesion(ev.ray_origin, ev.ray_direction, self.service.anatomy)
        if hit is not None:
            post(ev.client, lambda cid: self.service.set_target(cid, hit))

    # ---------------------------------------------------------------- GUI ---------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = ClientPanel(client, self.service, lesion_path=self.lesion_path, recordings=self.recordings)
        with self._panels_lock:
            self._panels[client.client_id] = panel

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self._panels.pop(client.client_id, None)
        self._dragging.discard(client.client_id)
        self.service.client_disconnected(client_name(client.client_id))

    def _update_gui(self, snap: Snapshot, plot: bool) -> None:
        with self._panels_lock:
            panels = list(self._panels.values())
        hist = np.array(self._history) if plot and self._history else None
        for p in panels:
            p.update(snap, hist)

    # ---------------------------------------------------------------- thread ------------------
    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="scene-update", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _run(self) -> None:
        period = 1.0 / self.scene_hz
        last_seq = -1
        k = 0
        t_next = time.perf_counter()
        while not self._stop.is_set():
            t_wake = time.perf_counter()
            late_s = t_wake - t_next
            snap = self.service.snapshot()
            if snap.seq != last_seq:
                last_seq = snap.seq
                self._history.append((snap.t_s, snap.tip_error_m * 1e3, snap.rcm_distance_m * 1e3))
                self.graph.add_trace_point(snap.tip_m)
                try:
                    with self.server.atomic():
                        self._update_scene(snap)
                        if k % 3 == 0:
                            self.graph.draw_trace()
                        if k % 3 == 1:
                            self._update_gui(snap, plot=k % 6 == 1)
                    self.server.flush()
                    self.frames_sent += 1
                    self.frame_log.append((time.time(), late_s, time.perf_counter() - t_wake))
                except Exception as exc:  # noqa: BLE001 - keep the scene thread alive, report once
                    if k < 3:
                        print(f"scene update failed: {exc!r}")
                k += 1
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.perf_counter()
