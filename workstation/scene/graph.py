"""The scene graph every browser sees (world frame = UR5 DH base, metres), and its per-frame update.

Scene tree (``T_parent_child`` poses, as viser takes them):

    /ur5                 T_world_urdfroot() — the URDF root; ViserUrdf poses the links with dh_to_urdf_cfg(q)
    /tool                T_world_flange(q) = T_world_snakebase(q) · T_flange_snakebase⁻¹
    /tool/actuation      box along flange z over [0, L_au]
    /tool/shaft          cylinder over [L_au, L_au + L_shaft]
    /tool/snakebase      Trans_z(L_au + L_shaft)
    /tool/snakebase/snake  tube mesh around the plant backbone (vertices updated per frame)
    /anatomy/cup, /anatomy/lesion, /rcm, /rcm/eps, /tip, /target (gizmo), /path, /trace

The graph only shows snapshots; the gizmo's and the lesion's event handlers are the caller's.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf
from viser.extras import ViserUrdf

from workstation.core import FloatArray, LesionPath, Snapshot
from workstation.kinematics import SnakePlant, urdf_model
from workstation.scene import meshes
from workstation.scene.urdf_pose import UrdfPoser, wxyz_from_matrix
from workstation.service import ControlPort

#: The snake tube is re-meshed when the cable moved more than this [m] (1 µm: invisible below).
SNAKE_REMESH_M = 1e-6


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


class SceneGraph:
    """The scene's nodes on ``server``, posed from ``service``'s snapshots.

    Args:
        server: the viser server.
        service: the control service (its model, anatomy and first snapshot).
        lesion_path: the planned path drawn at ``/path`` (None: none).
        trace_len: tip positions kept for the trace.
        on_lesion_click, on_gizmo: viser handlers for a click on the lesion and the gizmo's events.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        service: ControlPort,
        lesion_path: LesionPath | None,
        trace_len: int,
        on_lesion_click: Any,
        on_gizmo: Any,
    ) -> None:
        self.server = server
        self.service = service
        self.plant = SnakePlant()  # own instance: the plant's warm start is not shared with the loop
        self._trace: deque[FloatArray] = deque(maxlen=trace_len)
        sc = server.scene
        tool = service.model.tool
        anatomy = service.anatomy
        sc.set_up_direction("+z")
        cam = server.initial_camera
        cup = np.asarray(anatomy.cup_center_m)
        cam.look_at = (0.55 * cup[0], 0.55 * cup[1], cup[2] + 0.15)
        cam.position = (cup[0] + 0.75, cup[1] - 1.1, cup[2] + 0.75)
        T_root = urdf_model.T_world_urdfroot()
        sc.add_frame(
            "/ur5",
            show_axes=False,
            wxyz=vtf.SO3.from_matrix(T_root[:3, :3]).wxyz,
            position=T_root[:3, 3],
        )
        self.urdf = ViserUrdf(server, urdf_model.load_ur5_urdf(load_meshes=True), root_node_name="/ur5")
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
        verts, faces = meshes.tube_mesh(self.plant.backbone(0.0), r_tube)
        self.snake = sc.add_mesh_simple("/tool/snakebase/snake", verts, faces, color=(230, 200, 60))

        cup_mesh = meshes.cup_mesh(anatomy)
        sc.add_mesh_simple("/anatomy/cup", cup_mesh.vertices, cup_mesh.faces, color=(185, 185, 195), side="double")
        les = meshes.lesion_mesh(anatomy)
        self.lesion = sc.add_mesh_simple(
            "/anatomy/lesion", les.vertices, les.faces, color=(220, 90, 90), opacity=0.35, side="double"
        )
        self.lesion.on_click(on_lesion_click)

        snap = service.snapshot()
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
        self.gizmo.on_update(on_gizmo)
        if lesion_path is not None:
            self.show_path(lesion_path.points_m, lesion_path.closed)
        self.trace = sc.add_line_segments(
            "/trace", np.zeros((1, 2, 3)) + snap.tip_m, colors=(40, 120, 255), thickness=2.0, thickness_units="screen"
        )

    def show_path(self, path: FloatArray, closed: bool) -> None:
        """Draw the path ``path`` (N, 3) [m], world, at ``/path`` (replacing the one drawn)."""
        pts = np.vstack([path, path[:1]]) if closed else path
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        self.server.scene.add_line_segments(
            "/path", segs, colors=(255, 140, 0), thickness=2.0, thickness_units="screen"
        )

    def update(self, snap: Snapshot) -> None:
        """Pose the robot and the tool, re-mesh the snake, move the RCM, ε cylinder and tip marker."""
        q = np.asarray(snap.q)
        self.poser.update(urdf_model.dh_to_urdf_cfg(q[:6]))
        T = self.service.model.T_world_snakebase(q)
        p_flange = T[:3, 3] - self.service.model.tool.flange_to_snakebase_m * T[:3, 2]
        self.tool_frame.wxyz = wxyz_from_matrix(T[:3, :3])
        self.tool_frame.position = p_flange
        if abs(snap.cable_m - self._q_sdm_shown) > SNAKE_REMESH_M:
            verts, _ = meshes.tube_mesh(self.plant.backbone(snap.cable_m), self.service.model.tool.outer_diameter_m / 2)
            self.snake.vertices = verts.astype(np.float32)
            self._q_sdm_shown = snap.cable_m
        if snap.hole_index != self._hole_shown or snap.eps_m != self._eps_shown:
            self.rcm.position = snap.rcm_m
            self.eps_cyl.radius = snap.eps_m
            self.eps_cyl.wxyz = _wxyz_from_z(snap.entry_axis)
            self._hole_shown, self._eps_shown = snap.hole_index, snap.eps_m
        self.eps_cyl.color = rcm_color(snap.rcm_distance_m, snap.eps_m)
        self.tip_marker.position = snap.tip_m

    def add_trace_point(self, tip_m: FloatArray) -> None:
        """Keep ``tip_m`` for the trace (drawn at the next ``draw_trace``)."""
        self._trace.append(np.asarray(tip_m))

    def draw_trace(self) -> None:
        """Redraw ``/trace`` through the kept tip positions."""
        if len(self._trace) > 1:
            tr = np.array(self._trace)
            self.trace.points = np.stack([tr[:-1], tr[1:]], axis=1)
