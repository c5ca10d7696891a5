"""The viser scene and GUI of the workstation (world frame = UR5 DH base, metres).

Scene tree (``T_parent_child`` poses, as viser takes them):

    /ur5                 T_world_urdfroot() — the URDF root; ViserUrdf poses the links with dh_to_urdf_cfg(q)
    /tool                T_world_flange(q) = T_world_snakebase(q) · T_flange_snakebase⁻¹
    /tool/actuation      box along flange z over [0, L_au]
    /tool/shaft          cylinder over [L_au, L_au + L_shaft]
    /tool/snakebase      Trans_z(L_au + L_shaft)
    /tool/snakebase/snake  tube mesh around the plant backbone (vertices updated per frame)
    /anatomy/cup, /anatomy/lesion, /rcm, /rcm/eps, /target (gizmo), /path, /trace

Threads: ``SceneViewer`` runs its own update thread at ≤ 60 Hz reading the service's latest
snapshot; it never runs on the control loop's thread (``ViserUrdf.update_cfg`` costs ~5 ms) and
the loop never waits for it. GUI callbacks run on viser's threads and only post requests to the
service. Each browser gets its own GUI panel (so the callbacks know who pressed what), all see
the same scene; only the control holder's gizmo drags, clicks and buttons move the robot.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf
import viser.uplot
from numpy.typing import NDArray
from viser.extras import ViserUrdf

from workstation.core import anatomy as anat
from workstation.core.anatomy import LesionPath
from workstation.core.state import Snapshot
from workstation.core.types import FloatArray
from workstation.kinematics import urdf_model
from workstation.kinematics.snake_physics import SnakePlant
from workstation.scene import meshes
from workstation.scene.urdf_pose import UrdfPoser, wxyz_from_matrix
from workstation.service.errors import ServiceError
from workstation.service.port import ControlPort

#: Tube cross-section vertices of the snake mesh.
TUBE_SIDES = 12
#: The scene thread does not move the gizmo this long after a client's gizmo event [s].
GIZMO_QUIET_S = 0.5
#: Seconds of history in the live plot and the tip trace.
HISTORY_S = 10.0
#: The snake tube is re-meshed when the cable moved more than this [m] (1 µm: invisible below).
SNAKE_REMESH_M = 1e-6


#: Scene frames per second the server sends by default: 40, so that every client receives at
#: least 30 even when a frame or two is late (a frame costs ~1.5 ms of the scene thread).
SCENE_HZ = 40.0


def tube_mesh(frames: FloatArray, radius_m: float, sides: int = TUBE_SIDES) -> tuple[FloatArray, NDArray[np.int32]]:
    """Vertices and faces of a tube around backbone frames ``T_base_k`` (K, 4, 4), in the base frame.

    Ring k has ``sides`` vertices at ``p_k + r (cos φ x_k + sin φ y_k)``; quads between rings and
    a fan cap at each end. Faces depend only on (K, sides), so the mesh can be updated in place.
    Returns vertices (K·sides + 2, 3) [m] and faces (int32).
    """
    K = frames.shape[0]
    phi = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    x = frames[:, :3, 0]
    y = frames[:, :3, 1]
    p = frames[:, :3, 3]
    ring = p[:, None, :] + radius_m * (c[None, :, None] * x[:, None, :] + s[None, :, None] * y[:, None, :])
    verts = np.concatenate([ring.reshape(-1, 3), p[:1], p[-1:]])
    return verts, _tube_faces(K, sides)


@lru_cache(maxsize=8)
def _tube_faces(K: int, sides: int) -> NDArray[np.int32]:
    """Faces of ``tube_mesh`` (cached: they depend only on the sizes; read-only)."""
    faces = []
    for k in range(K - 1):
        for j in range(sides):
            a, b = k * sides + j, k * sides + (j + 1) % sides
            faces += [(a, b, b + sides), (a, b + sides, a + sides)]
    c0, c1 = K * sides, K * sides + 1
    last = (K - 1) * sides
    for j in range(sides):
        faces.append((c0, (j + 1) % sides, j))
        faces.append((c1, last + j, last + (j + 1) % sides))
    out = np.array(faces, dtype=np.int32)
    out.flags.writeable = False
    return out


def rcm_color(distance_m: float, eps_m: float) -> tuple[int, int, int]:
    """Colour of the ε cylinder: green below 50 % of ε, amber up to 90 %, red beyond."""
    ratio = distance_m / eps_m if eps_m > 0 else 1.0
    if ratio < 0.5:
        return (60, 200, 90)
    if ratio < 0.9:
        return (240, 180, 40)
    return (230, 40, 40)


def _wxyz_from_z(axis: FloatArray) -> FloatArray:
    """Quaternion of a rotation taking +z to ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    return np.asarray(vtf.SO3.from_matrix(np.column_stack([x, y, a])).wxyz, dtype=float)


def _hole_name(anatomy: anat.Anatomy, point_m: tuple[float, float, float]) -> str:
    """The name of the screw hole centered nearest to ``point_m``."""
    holes = anatomy.holes()
    d = [float(np.linalg.norm(np.asarray(h.point_m) - np.asarray(point_m))) for h in holes]
    return holes[int(np.argmin(d))].name


def client_name(client_id: int) -> str:
    """The service's id for a browser client."""
    return f"client {client_id}"


@dataclass
class _ClientPanel:
    """One browser's GUI handles."""

    client: viser.ClientHandle
    status: Any
    enable: Any
    readout: Any
    plot: Any
    hole: Any
    speed: Any
    eps: Any
    sides: Any
    last: dict[str, Any] = field(default_factory=dict)
    record: Any = None  # (record button, stop button, status markdown) when recordings are attached
    #: The checkbox follows ``Snapshot.enabled`` only from this snapshot on: the ones published
    #: before the client's own toggle was applied would switch it back (a flicker, once seen by a test).
    enable_from_seq: int = 0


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
        self.anatomy = service.anatomy
        self.plant = SnakePlant()  # own instance: the plant's warm start is not shared with the loop
        self.lesion_path = lesion_path
        self.frames_sent = 0
        #: The scene thread's last frames: (wall s at wake-up, wake-up lateness s, frame work s).
        self.frame_log: deque[tuple[float, float, float]] = deque(maxlen=8192)
        self._panels: dict[int, _ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self._history: deque[tuple[float, float, float]] = deque(maxlen=int(HISTORY_S * self.scene_hz) + 1)
        self._trace: deque[FloatArray] = deque(maxlen=int(HISTORY_S * self.scene_hz) + 1)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._dragging: set[int] = set()
        self._gizmo_pos = np.zeros(3)
        self._gizmo_lock = threading.Lock()
        self._gizmo_event_t = 0.0
        self._build_scene()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ---------------------------------------------------------------- scene -------------------
    def _build_scene(self) -> None:
        sc = self.server.scene
        tool = self.service.model.tool
        sc.set_up_direction("+z")
        cam = self.server.initial_camera
        cup = np.asarray(self.anatomy.cup_center_m)
        cam.look_at = (0.55 * cup[0], 0.55 * cup[1], cup[2] + 0.15)
        cam.position = (cup[0] + 0.75, cup[1] - 1.1, cup[2] + 0.75)
        T_root = urdf_model.T_world_urdfroot()
        sc.add_frame(
            "/ur5",
            show_axes=False,
            wxyz=vtf.SO3.from_matrix(T_root[:3, :3]).wxyz,
            position=T_root[:3, 3],
        )
        self.urdf = ViserUrdf(self.server, urdf_model.load_ur5_urdf(load_meshes=True), root_node_name="/ur5")
        self.poser = UrdfPoser(self.urdf)
        self.tool_frame = sc.add_frame("/tool", show_axes=False)
        L_au, L_sh = tool.actuation_len_m, tool.shaft_len_m
        sc.add_box(
            "/tool/actuation",
            color=(90, 110, 140),
            dimensions=(0.05, 0.05, L_au),
            position=(0.0, 0.0, L_au / 2),
        )
        r_tube = tool.outer_diameter_m / 2
        sc.add_cylinder(
            "/tool/shaft",
            radius=r_tube,
            height=L_sh,
            color=(200, 200, 210),
            position=(0.0, 0.0, L_au + L_sh / 2),
        )
        sc.add_frame("/tool/snakebase", show_axes=False, position=(0.0, 0.0, L_au + L_sh))
        self._q_sdm_shown = -1.0
        verts, faces = tube_mesh(self.plant.backbone(0.0), r_tube)
        self.snake = sc.add_mesh_simple("/tool/snakebase/snake", verts, faces, color=(230, 200, 60))

        cup_mesh = meshes.cup_mesh(self.anatomy)
        sc.add_mesh_simple("/anatomy/cup", cup_mesh.vertices, cup_mesh.faces, color=(185, 185, 195), side="double")
        les = meshes.lesion_mesh(self.anatomy)
        self.lesion = sc.add_mesh_simple(
            "/anatomy/lesion", les.vertices, les.faces, color=(220, 90, 90), opacity=0.35, side="double"
        )
        self.lesion.on_click(self._on_lesion_click)

        snap = self.service.snapshot()
        self.rcm = sc.add_icosphere("/rcm", radius=0.0012, color=(255, 255, 255), position=snap.rcm_m)
        self.eps_cyl = sc.add_cylinder(
            "/rcm/eps",
            radius=snap.eps_m,
            height=0.012,
            color=rcm_color(snap.rcm_distance_m, snap.eps_m),
            opacity=0.45,
            wxyz=_wxyz_from_z(snap.entry_axis),
        )
        self._eps_shown = snap.eps_m
        self._hole_shown = snap.hole_index
        self.tip_marker = sc.add_icosphere("/tip", radius=0.0008, color=(40, 120, 255), position=snap.tip_m)
        self.gizmo = sc.add_transform_controls(
            "/target", scale=0.03, disable_rotations=True, position=snap.target_m, depth_test=False
        )
        self._gizmo_pos = np.array(snap.target_m)
        self.gizmo.on_update(self._on_gizmo)
        if self.lesion_path is not None:
            self._show_path(self.lesion_path.points_m, self.lesion_path.closed)
        self.trace = sc.add_line_segments(
            "/trace", np.zeros((1, 2, 3)) + snap.tip_m, colors=(40, 120, 255), thickness=2.0, thickness_units="screen"
        )

    def _show_path(self, path: FloatArray, closed: bool) -> None:
        pts = np.vstack([path, path[:1]]) if closed else path
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        self.server.scene.add_line_segments(
            "/path", segs, colors=(255, 140, 0), thickness=2.0, thickness_units="screen"
        )

    def _update_scene(self, snap: Snapshot) -> None:
        q = np.asarray(snap.q)
        self.poser.update(urdf_model.dh_to_urdf_cfg(q[:6]))
        T = self.service.model.T_world_snakebase(q)
        p_flange = T[:3, 3] - self.service.model.tool.flange_to_snakebase_m * T[:3, 2]
        self.tool_frame.wxyz = wxyz_from_matrix(T[:3, :3])
        self.tool_frame.position = p_flange
        if abs(snap.cable_m - self._q_sdm_shown) > SNAKE_REMESH_M:
            verts, _ = tube_mesh(self.plant.backbone(snap.cable_m), self.service.model.tool.outer_diameter_m / 2)
            self.snake.vertices = verts.astype(np.float32)
            self._q_sdm_shown = snap.cable_m
        if snap.hole_index != self._hole_shown or snap.eps_m != self._eps_shown:
            self.rcm.position = snap.rcm_m
            self.eps_cyl.radius = snap.eps_m
            self.eps_cyl.wxyz = _wxyz_from_z(snap.entry_axis)
            self._hole_shown, self._eps_shown = snap.hole_index, snap.eps_m
        self.eps_cyl.color = rcm_color(snap.rcm_distance_m, snap.eps_m)
        self.tip_marker.position = snap.tip_m
        target = np.asarray(snap.target_m)
        with self._gizmo_lock:
            quiet = time.monotonic() - self._gizmo_event_t > GIZMO_QUIET_S
            if quiet and not self._dragging and float(np.linalg.norm(target - self._gizmo_pos)) > 1e-6:
                self.gizmo.position = target
                self._gizmo_pos = target.copy()

    # ---------------------------------------------------------------- recording hooks ---------
    def render_frame(self, snap: Snapshot) -> None:
        """Show ``snap`` in the scene without the update thread (headless scene recordings):
        the same scene update as one frame of the thread, the tip trace every third frame."""
        self._trace.append(np.asarray(snap.tip_m))
        self._rendered = getattr(self, "_rendered", 0) + 1
        with self.server.atomic():
            self._update_scene(snap)
            if self._rendered % 3 == 1 and len(self._trace) > 1:
                tr = np.array(self._trace)
                self.trace.points = np.stack([tr[:-1], tr[1:]], axis=1)
        self.server.flush()

    def show_path(self, path: FloatArray, closed: bool) -> None:
        """Replace the path drawn in the scene (waypoints [m], world)."""
        self._show_path(np.asarray(path, dtype=float), closed)

    def _add_record_controls(self, client: viser.ClientHandle) -> tuple[Any, Any, Any]:
        """The "Recording" folder: record / stop (any client may record) and the elapsed time and size."""
        recs = self.recordings
        gui = client.gui
        with gui.add_folder("Recording"):
            record = gui.add_button("Record", icon=viser.Icon.PLAYER_RECORD, hint="Telemetry (MCAP) and this 3D scene")
            stop = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP, disabled=True)
            status = gui.add_markdown("not recording")

        @record.on_click
        def _(_: Any) -> None:
            try:
                info = recs.start(started_by=client_name(client.client_id))
            except Exception as exc:  # noqa: BLE001 - refused (one runs already) or the disk failed
                client.add_notification("Not recording", str(exc), auto_close_seconds=5.0, color="red")
                return
            client.add_notification("Recording", f"Recording {info.id}", auto_close_seconds=3.0)

        @stop.on_click
        def _(_: Any) -> None:
            active = recs.active
            if active is None:
                return
            try:
                info = recs.stop(active.id)
            except Exception as exc:  # noqa: BLE001 - e.g. the disk is full: tell, keep the GUI alive
                client.add_notification("Recording not saved", str(exc), auto_close_seconds=8.0, color="red")
                return
            client.add_notification(
                "Recording saved",
                f"{info.id}: {info.duration_s:.1f} s, {info.size_bytes / 1e6:.1f} MB — replay at /recordings/{info.id}",
                auto_close_seconds=8.0,
            )

        return record, stop, status

    def _update_record_controls(self, p: _ClientPanel) -> None:
        record, stop, status = p.record
        active = self.recordings.active
        if active is not None:
            m, s = divmod(active.duration_s, 60.0)
            text = f"🔴 **REC** {active.id} · {int(m):02d}:{s:04.1f} · {active.mcap_bytes / 1e6:.1f} MB telemetry"
        else:
            text = "not recording"
        _set_if_changed(p, "rec_status", status, "content", text)
        _set_if_changed(p, "rec_on", record, "disabled", active is not None)
        _set_if_changed(p, "rec_off", stop, "disabled", active is None)

    # ---------------------------------------------------------------- target sources ----------
    @property
    def gizmo_event_t(self) -> float:
        """``time.monotonic()`` of the last gizmo event from any client [s]."""
        return self._gizmo_event_t

    def _holder_or_tell(self, client: viser.ClientHandle | None, client_id: int | None) -> bool:
        """True if ``client_id`` holds control; otherwise tell that client who does."""
        if client_id is None:
            return False
        if self.service.holder == client_name(client_id):
            return True
        if client is not None:
            holder = self.service.holder
            client.add_notification(
                "View only",
                f"Control is held by {holder}." if holder else "Take control first.",
                auto_close_seconds=4.0,
                color="yellow",
            )
        return False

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
            if not self._holder_or_tell(ev.client if ev.phase == "start" else None, ev.client_id):
                if ev.client_id is not None:
                    self.gizmo.position = self.service.snapshot().target_m  # undo a viewer's drag
                    self._gizmo_pos = np.array(self.service.snapshot().target_m)
                return
            if ev.phase == "start":
                return  # the pose arrives with the updates
            pos = np.asarray(self.gizmo.position, dtype=float)
            self._gizmo_pos = pos.copy()
        self._post(ev.client, lambda cid: self.service.set_target(cid, pos))

    def _on_lesion_click(self, ev: Any) -> None:
        if not self._holder_or_tell(ev.client, ev.client_id):
            return
        hit = anat.ray_hit_lesion(ev.ray_origin, ev.ray_direction, self.anatomy)
        if hit is not None:
            self._post(ev.client, lambda cid: self.service.set_target(cid, hit))

    def _post(self, client: viser.ClientHandle | None, fn: Callable[[str], object]) -> bool:
        """Run a service request for ``client``; a refusal is shown to that client."""
        if client is None:
            return False
        try:
            fn(client_name(client.client_id))
            return True
        except ServiceError as exc:
            client.add_notification("Refused", str(exc), auto_close_seconds=5.0, color="red")
            return False

    # ---------------------------------------------------------------- GUI ---------------------
    def _button(self, client: viser.ClientHandle, fn: Callable[[str], object]) -> Callable[[Any], None]:
        """A click callback that posts ``fn(client id)`` and reports a refusal to the client."""

        def cb(_: Any) -> None:
            self._post(client, fn)

        return cb

    def _on_connect(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        svc = self.service
        st = svc.settings
        status = gui.add_markdown("**Control:** …")
        take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
        release = gui.add_button("Release control")
        enable: Any = gui.add_checkbox("Enable motion", False, hint="Deadman-style: nothing moves until this is on")
        estop = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP)
        reset = gui.add_button("Reset e-stop")
        with gui.add_folder("Entry"):
            names = [h.name for h in svc.holes]
            hole = gui.add_dropdown("Screw hole", names, initial_value=names[svc.snapshot().hole_index])
            redock = gui.add_button("Re-dock")
        with gui.add_folder("Controller"):
            speed = gui.add_slider("Tip speed (mm/s)", 1.0, 50.0, 0.5, st.tip_speed_max_m_s * 1e3)
            eps = gui.add_slider("ε (mm)", 0.2, 3.0, 0.05, st.eps_m * 1e3)
            sides = gui.add_slider("Polygon sides", 4, 32, 1, st.polygon_sides)
        with gui.add_folder("Path"):
            run = gui.add_button("Run lesion path")
            stop = gui.add_button("Stop path")
        readout = gui.add_markdown("")
        t0 = np.zeros(1)
        plot = gui.add_uplot(
            (t0, t0, t0),
            (
                viser.uplot.Series(label="t (s)"),
                viser.uplot.Series(label="tip error (mm)", stroke="#1f77b4", width=2),
                viser.uplot.Series(label="RCM distance (mm)", stroke="#d62728", width=2),
            ),
            title="Tip error and RCM distance",
            aspect=1.6,
        )
        panel = _ClientPanel(client, status, enable, readout, plot, hole, speed, eps, sides)

        take.on_click(self._button(client, svc.take_control))
        release.on_click(self._button(client, svc.release_control))
        estop.on_click(self._button(client, svc.estop))  # open to every client
        reset.on_click(self._button(client, svc.reset_estop))

        @enable.on_update
        def _(ev: Any) -> None:
            if ev.client_id is None:  # our own refresh of the checkbox
                return
            ok = self._post(client, svc.enable if enable.value else svc.disable)
            if not ok:
                enable.value = svc.snapshot().enabled
            else:  # applied at the loop's next period: the one in progress may not have seen it
                panel.enable_from_seq = svc.snapshot().seq + 2

        @redock.on_click
        def _(_: Any) -> None:
            idx = names.index(hole.value)
            if not self._holder_or_tell(client, client.client_id):
                return
            if svc.snapshot().enabled:
                self._confirm_redock(client, idx)
            else:
                self._redock(client, idx)

        def _setting(name: str, handle: Any, scale: float, cast: Callable[[Any], Any]) -> None:
            @handle.on_update
            def _(ev: Any) -> None:
                if ev.client_id is None:
                    return
                self._post(client, lambda c: svc.update_settings(c, **{name: cast(handle.value * scale)}))

        _setting("tip_speed_max_m_s", speed, 1e-3, float)
        _setting("eps_m", eps, 1e-3, float)
        _setting("polygon_sides", sides, 1.0, int)

        @run.on_click
        def _(_: Any) -> None:
            snap = svc.snapshot()
            plan = self.lesion_path
            if plan is None:
                client.add_notification("No lesion path", "No lesion path is planned.", color="red")
                return
            if float(np.linalg.norm(np.asarray(snap.rcm_m) - np.asarray(plan.entry_point_m))) > 1e-4:
                hole = _hole_name(self.anatomy, plan.entry_point_m)
                client.add_notification(
                    "Wrong entry", f"The lesion path is planned through {hole}; re-dock there.", color="red"
                )
                return
            path, speed, closed = plan.points_m, plan.speed_m_s, plan.closed
            ids: list[int] = []
            posted = self._post(client, lambda c: ids.append(svc.run_path(c, path, speed, closed)))
            if posted and self.recordings is not None:
                self.recordings.note_path(ids[0], path, speed, closed)  # the path's waypoints into a recording

        stop.on_click(self._button(client, svc.stop_path))
        if self.recordings is not None:
            panel.record = self._add_record_controls(client)
        with self._panels_lock:
            self._panels[client.client_id] = panel

    def _confirm_redock(self, client: viser.ClientHandle, idx: int) -> None:
        with client.gui.add_modal("Re-dock while enabled?") as modal:
            client.gui.add_markdown("Motion is enabled. Disable motion and re-dock into the chosen hole?")
            yes = client.gui.add_button("Disable and re-dock", color="red")
            no = client.gui.add_button("Cancel")

            @yes.on_click
            def _(_: Any) -> None:
                modal.close()
                if self._post(client, self.service.disable):
                    self._redock(client, idx)

            no.on_click(lambda _: modal.close())

    def _redock(self, client: viser.ClientHandle, idx: int) -> None:
        note = client.add_notification("Re-docking", f"Docking into {self.service.holes[idx].name}…", loading=True)
        self._post(client, lambda c: self.service.redock(c, idx))
        note.remove()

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
            me = client_name(p.client.client_id)
            if snap.holder is None:
                who = "free — press *Take control*"
            elif snap.holder == me:
                who = f"**you** ({me})"
            else:
                who = f"held by **{snap.holder}** (you are {me}, view only)"
            status = f"**Control:** {who}" + ("  \n🛑 **E-STOP latched**" if snap.estop else "")
            if snap.fault:
                status += f"  \n⚠️ **Fault:** {snap.fault}"
            _set_if_changed(p, "status", p.status, "content", status)
            if p.enable.value != snap.enabled and snap.seq >= p.enable_from_seq:
                p.enable.value = snap.enabled
            loop_hz = 1.0 / snap.period_mean_s if snap.period_mean_s > 0 else 0.0
            text = (
                f"| | |\n|---|---|\n"
                f"| mode | {snap.mode} |\n"
                f"| tip error | {snap.tip_error_m * 1e3:.3f} mm |\n"
                f"| RCM distance | {snap.rcm_distance_m * 1e3:.3f} / {snap.eps_m * 1e3:.2f} mm |\n"
                f"| cable | {snap.cable_m * 1e3:.3f} mm |\n"
                f"| solve / step | {snap.solve_us:.0f} / {snap.step_us:.0f} µs |\n"
                f"| loop | {loop_hz:.1f} Hz (max period {snap.period_max_s * 1e3:.2f} ms) |\n"
                f"| solver | {snap.status} {snap.message} |\n"
                f"| hole | {self.service.holes[snap.hole_index].name} |\n"
                f"| robot | {'hardware' if snap.hardware else 'simulation'}: arm {snap.arm_link}, "
                f"cable {snap.cable_link} |\n"
                f"| path | {snap.path_progress * 100:.0f} % |"
            )
            _set_if_changed(p, "readout", p.readout, "content", text)
            if hist is not None and len(hist) > 1:
                p.plot.data = (hist[:, 0] - hist[-1, 0], hist[:, 1], hist[:, 2])
            if p.record is not None:
                self._update_record_controls(p)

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
                self._trace.append(np.asarray(snap.tip_m))
                try:
                    with self.server.atomic():
                        self._update_scene(snap)
                        if k % 3 == 0 and len(self._trace) > 1:
                            tr = np.array(self._trace)
                            self.trace.points = np.stack([tr[:-1], tr[1:]], axis=1)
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


def _set_if_changed(panel: _ClientPanel, key: str, handle: Any, attr: str, value: Any) -> None:
    if panel.last.get(key) != value:
        setattr(handle, attr, value)
        panel.last[key] = value
