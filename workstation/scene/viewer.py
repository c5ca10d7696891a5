"""The workstation's viser scene and GUI: one ``SceneGraph`` all browsers see, one ``ClientPanel``
per browser (so the callbacks know who pressed what), each authorized browser's own target gizmo,
lesion clicks, the camera views (``views``) and the keyboard / gamepad jog (``jog.Jogger``).

Threads: ``SceneViewer`` runs its own update thread at ≤ 60 Hz reading the service's latest
snapshot; it never runs on the control loop's thread and the loop never waits for it. GUI and
scene callbacks run on viser's threads and only post requests to the service. A browser without
the token (``access.SceneAccess``) is view only (scene, state, E-STOP); only the control holder's
drags, clicks and buttons move the robot, and only to targets the tool can reach. See ``docs/scene.md``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import viser

from workstation.core import FloatArray, LesionPath, Snapshot
from workstation.scene import meshes
from workstation.scene.access import SceneAccess
from workstation.scene.client import client_name, holder_or_tell, post, view_only_notice
from workstation.scene.coverage_view import CoverageView
from workstation.scene.front import VIEW_ONLY
from workstation.scene.graph import SceneGraph
from workstation.scene.jog import Jogger, camera_tuple
from workstation.scene.panel import ClientPanel
from workstation.scene.views import VIEW_NAMES
from workstation.service import ControlPort, CoverageTracker, Reach

#: The scene thread does not move the gizmo this long after a client's gizmo event [s].
GIZMO_QUIET_S = 0.5
#: Seconds of history in the live plot and the tip trace.
HISTORY_S = 10.0
#: Scene frames per second the server sends by default: 40, so that every client receives at
#: least 30 even when a frame or two is late.
SCENE_HZ = 40.0


@dataclass
class _Gizmo:
    """One authorized client's own target gizmo and what the scene thread needs to know of it."""

    handle: Any
    shown: FloatArray
    dragging: bool = False
    event_t: float = 0.0
    #: Why the current drag's pose is refused ('' if it is not), told once per drag.
    refused: str = ""
    lock: threading.Lock = field(default_factory=threading.Lock)


class SceneViewer:
    """The scene and per-client GUI for one ``ControlService``.

    Args:
        server: the viser server.
        service: the control service (read through snapshots, commanded through its API).
        scene_hz: scene update rate (≤ 60 Hz).
        recordings: a ``workstation.recording.manager.RecordingManager`` for the GUI's record /
            stop controls (None: no controls).
        lesion_path: the planned lesion path the panel runs and the scene shows (None: none).
        access: who may do what (``SceneAccess``); None: every client is view only.
        pelvis: the pelvis surface drawn translucent (``ClosedSurface``; None: none).
        coverage: the lesion's coverage (``service.CoverageTracker``), drawn on the lesion and in the
            readout (None: not shown).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        service: ControlPort,
        scene_hz: float = SCENE_HZ,
        recordings: Any = None,
        lesion_path: LesionPath | None = None,
        access: SceneAccess | None = None,
        pelvis: Any = None,
        coverage: CoverageTracker | None = None,
    ) -> None:
        self.server = server
        self.coverage = coverage
        self.access = access
        self.reach = Reach(service)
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
        self._gizmos: dict[int, _Gizmo] = {}
        self._gizmo_event_t = 0.0
        self._gizmo_listeners: list[Callable[[Any], None]] = []
        self.graph = SceneGraph(server, service, lesion_path, history_len, self._on_lesion_click, pelvis)
        self.coverage_view = CoverageView(server, coverage) if coverage is not None else None
        self._clients: dict[int, viser.ClientHandle] = {}
        self.jogger = Jogger(service, self._camera_of, self._notify, self.reach)
        if access is not None:
            access.on_jog = self._on_jog
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ---------------------------------------------------------------- scene -------------------
    def _update_scene(self, snap: Snapshot) -> None:
        self.graph.update(snap)
        if self.coverage_view is not None:
            self.coverage_view.update()
        target = np.asarray(snap.target_m)
        now = time.monotonic()
        with self._panels_lock:
            gizmos = list(self._gizmos.values())
        for g in gizmos:  # each client's own gizmo follows the target, except while it drags it
            with g.lock:
                quiet = not g.dragging and now - g.event_t > GIZMO_QUIET_S
                if quiet and float(np.linalg.norm(target - g.shown)) > 1e-6:
                    g.handle.position = target
                    g.shown = target.copy()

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

    def add_gizmo_listener(self, fn: Callable[[Any], None]) -> None:
        """Call ``fn(event)`` for every gizmo event of any client, before it is handled (benchmarks)."""
        self._gizmo_listeners.append(fn)

    def client_of_session(self, session: str) -> int | None:
        """The viser client id of a page's session id (``window.__sdmSession``; tests, benchmarks)."""
        return None if self.access is None else self.access.client_of_session(session)

    def _authorized(self, client_id: int | None) -> bool:
        return client_id is not None and self.access is not None and self.access.grant(client_id).authorized

    def _on_gizmo(self, g: _Gizmo, ev: Any) -> None:
        """A drag of one client's own gizmo: the holder's moves the target if the tool can reach it;
        anyone else's is undone (on that client's gizmo only).

        viser runs sync callbacks on a thread pool, so the phases may run out of order; the
        scene thread leaves a gizmo alone while its client drags it or for ``GIZMO_QUIET_S``
        after its last event, so it never overwrites a pose that just arrived.
        """
        for fn in self._gizmo_listeners:
            fn(ev)
        client = ev.client
        with g.lock:
            g.event_t = self._gizmo_event_t = time.monotonic()
            if ev.phase == "start":
                g.dragging, g.refused = True, ""
            elif ev.phase == "end":
                g.dragging = False
            if not holder_or_tell(self.service, client if ev.phase == "start" else None, ev.client_id):
                self._put_back(g)  # undo a non-holder's drag
                return
            if ev.phase == "start":
                return  # the pose arrives with the updates
            pos = np.array(ev.target.position, dtype=float)
            why = self.reach.why_unreachable(pos)
            if why is not None:
                if not g.refused and client is not None:  # once per drag
                    client.add_notification(
                        "Target refused", f"outside the reachable workspace: {why}", auto_close_seconds=5.0, color="red"
                    )
                g.refused = why
                if ev.phase == "end":
                    self._put_back(g)
                return
            g.refused = ""
            g.shown = pos.copy()
        post(client, lambda cid: self.service.set_target(cid, pos))

    def _put_back(self, g: _Gizmo) -> None:
        """Put a gizmo back at the loop's target (under ``g.lock``)."""
        target = np.array(self.service.snapshot().target_m, dtype=float)
        g.handle.position = target
        g.shown = target

    def _on_lesion_click(self, ev: Any) -> None:
        if not self._authorized(ev.client_id):
            if ev.client is not None:
                view_only_notice(ev.client)
            return
        if not holder_or_tell(self.service, ev.client, ev.client_id):
            return
        hit = meshes.ray_hit_mesh(self.graph.lesion_vertices, self.graph.lesion_faces, ev.ray_origin, ev.ray_direction)
        if hit is None:
            return
        why = self.reach.why_unreachable(hit)
        if why is not None:
            ev.client.add_notification(
                "Target refused", f"outside the reachable workspace: {why}", auto_close_seconds=5.0, color="red"
            )
            return
        post(ev.client, lambda cid: self.service.set_target(cid, hit))

    # ---------------------------------------------------------------- views and jog ----------
    def set_view(self, client: viser.ClientHandle, name: str) -> None:
        """Move ``client``'s camera to the view ``name`` (``views.VIEW_NAMES``)."""
        view = self.graph.views(self.service.snapshot())[name]
        with client.atomic():
            client.camera.up_direction = tuple(view.up)
            client.camera.position = tuple(view.position)
            client.camera.look_at = tuple(view.look_at)

    def _camera_of(self, client_id: int) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        with self._panels_lock:
            client = self._clients.get(client_id)
        return None if client is None else camera_tuple(client)

    def _notify(self, client_id: int, title: str, text: str) -> None:
        with self._panels_lock:
            client = self._clients.get(client_id)
        if client is not None:
            client.add_notification(title, text, auto_close_seconds=5.0, color="red")

    def _on_jog(self, client_id: int, command: tuple[float, float, float]) -> None:
        """An authorized page's jog command (the front's event loop: only stored)."""
        if self._authorized(client_id):
            self.jogger.command(client_id, np.asarray(command))

    # ---------------------------------------------------------------- GUI ---------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        grant = VIEW_ONLY if self.access is None else self.access.grant(client.client_id)
        view = client.gui.add_button_group("View", VIEW_NAMES)
        view.on_click(lambda ev: self.set_view(ev.client, ev.target.value) if ev.client is not None else None)
        panel = ClientPanel(
            client,
            self.service,
            grant.authorized,
            lesion_path=self.lesion_path,
            recordings=self.recordings,
            coverage=self.coverage,
        )
        gizmo = None
        if grant.authorized:  # its own gizmo: it shadows the shared target marker for this client only
            target = np.array(self.service.snapshot().target_m, dtype=float)
            handle = client.scene.add_transform_controls(
                "/target", scale=0.03, disable_rotations=True, position=target, depth_test=False
            )
            gizmo = _Gizmo(handle, target)
            handle.on_update(partial(self._on_gizmo, gizmo))
        with self._panels_lock:
            self._panels[client.client_id] = panel
            self._clients[client.client_id] = client
            if gizmo is not None:
                self._gizmos[client.client_id] = gizmo

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self._panels.pop(client.client_id, None)
            self._gizmos.pop(client.client_id, None)
            self._clients.pop(client.client_id, None)
        self.jogger.forget(client.client_id)
        if self.access is not None:
            self.access.forget(client.client_id)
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
            self.jogger.start()

    def stop(self) -> None:
        self.jogger.stop()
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
