"""The scene graph every browser sees (world frame = UR5 DH base, metres), and its per-frame update.

Scene tree (``T_parent_child`` poses, as viser takes them):

    /ur5                 T_world_urdfroot() — the URDF root; ViserUrdf poses the links with dh_to_urdf_cfg(q)
    /tool                T_world_flange(q) = T_world_snakebase(q) · T_flange_snakebase⁻¹
    /tool/actuation      box along flange z over [0, L_au]
    /tool/shaft          cylinder over [L_au, L_au + L_shaft]
    /tool/snakebase      Trans_z(L_au + L_shaft)
    /tool/snakebase/snake  tube mesh around the plant backbone (vertices updated per frame)
    /anatomy/cup, /anatomy/pelvis (translucent), /anatomy/lesion (coloured by the tip's distance to its wall),
    /anatomy/coverage (the swept voxels), /fixtures/plane_i (translucent quads), /rcm, /rcm/eps, /tip,
    /target (a marker), /path, /trace

The graph only shows snapshots. The draggable target gizmos are per client (``SceneViewer``: each
authorized client's own ``/target`` shadows the marker for it); the lesion's click handler is the caller's.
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
from workstation.scene.views import SITE, View, views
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


#: The lesion wall turns amber when the tip is this close to it [m], red on or beyond it.
WALL_NEAR_M = 0.002
#: The drawn cup's grid step [°]: 3° (~29k faces) keeps the software-rendered close-up site view light.
CUP_STEP_DEG = 3.0
#: Side of a drawn fixture plane [m].
PLANE_SIZE_M = 0.04


def wall_color(outside_m: float) -> tuple[int, int, int]:
    """Colour of the lesion wall from the tip's signed distance to it (> 0 outside) [m]: pink well
    inside, amber within ``WALL_NEAR_M``, red on the wall (within 0.1 mm) or beyond."""
    if outside_m > -1e-4:
        return (235, 40, 40)
    if outside_m > -WALL_NEAR_M:
        return (245, 175, 40)
    return (220, 120, 140)


def plane_quad(point_m: FloatArray, normal: FloatArray, size_m: float = PLANE_SIZE_M) -> tuple[FloatArray, FloatArray]:
    """A square of side ``size_m`` centred at ``point_m`` ⟂ ``normal`` (vertices (4, 3) [m], faces (2, 3))."""
    n = np.asarray(normal, dtype=float) / float(np.linalg.norm(normal))
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, ref)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    h = size_m / 2
    p = np.asarray(point_m, dtype=float)
    verts = np.array([p - h * u - h * v, p + h * u - h * v, p + h * u + h * v, p - h * u + h * v])
    return verts, np.array([[0, 1, 2], [0, 2, 3]])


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
        on_lesion_click: viser handler for a click on the lesion.
        pelvis: the pelvis (bone) surface drawn translucent (a ``ClosedSurface``; None: none).
    """

    def __init__(
        self,
        server: viser.ViserServer,
        service: ControlPort,
        lesion_path: LesionPath | None,
        trace_len: int,
        on_lesion_click: Any,
        pelvis: Any = None,
    ) -> None:
        self.server = server
        self.service = service
        self.plant = SnakePlant()  # own instance: the plant's warm start is not shared with the loop
        self._trace: deque[FloatArray] = deque(maxlen=trace_len)
        sc = server.scene
        tool = service.model.tool
        anatomy = service.anatomy
        sc.set_up_direction("+z")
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

        cup_mesh = meshes.cup_mesh(anatomy, step_deg=CUP_STEP_DEG)
        # translucent, so the snake behind the cup shows
        sc.add_mesh_simple(
            "/anatomy/cup", cup_mesh.vertices, cup_mesh.faces, color=(185, 185, 195), opacity=0.3, side="double"
        )
        if pelvis is not None:
            sc.add_mesh_simple(
                "/anatomy/pelvis", pelvis.vertices, pelvis.faces, color=(230, 220, 190), opacity=0.18, side="double"
            )
        # The lesion the loop's distances and fixtures use (a mesh from a file, or the anatomy's ellipsoid).
        wall = getattr(service, "lesion", None)
        if wall is None:
            ell = meshes.lesion_mesh(anatomy)
            les_v, les_f = ell.vertices, ell.faces
        else:
            les_v, les_f = wall.vertices, wall.faces
        #: The lesion wall's triangles (world) for clicks; its centre for the views.
        self.lesion_vertices, self.lesion_faces = np.asarray(les_v, dtype=float), np.asarray(les_f)
        self.lesion_center = self.lesion_vertices.mean(axis=0)
        self._wall_shown = wall_color(-1.0)
        self.lesion = sc.add_mesh_simple(
            "/anatomy/lesion", les_v, les_f, color=self._wall_shown, opacity=0.35, side="double"
        )
        self.lesion.on_click(on_lesion_click)
        self._fixtures_shown: Any = None
        self._planes: list[Any] = []

        snap = service.snapshot()
        site = self.views(snap)[SITE]  # new pages open on the surgical site
        cam = server.initial_camera
        cam.position, cam.look_at, cam.up = tuple(site.position), tuple(site.look_at), tuple(site.up)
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
        self.target_marker = sc.add_icosphere("/target", radius=0.001, color=(255, 140, 0), position=snap.target_m)
        self._target_shown = np.array(snap.target_m, dtype=float)
        if lesion_path is not None:
            self.show_path(lesion_path.points_m, lesion_path.closed)
        self.trace = sc.add_line_segments(
            "/trace", np.zeros((1, 2, 3)) + snap.tip_m, colors=(40, 120, 255), thickness=2.0, thickness_units="screen"
        )

    def views(self, snap: Snapshot) -> dict[str, View]:
        """The camera views (``views.VIEW_NAMES``) for the hole the tool is docked in at ``snap``."""
        return views(self.service.anatomy, snap.rcm_m, snap.entry_axis, self.lesion_center)

    def show_fixtures(self) -> None:
        """Draw the fixture planes (translucent quads) when the service's fixtures changed."""
        spec = self.service.fixtures
        if spec == self._fixtures_shown:
            return
        for h in self._planes:
            h.remove()
        self._planes = []
        for i, plane in enumerate(spec.planes):
            verts, faces = plane_quad(np.asarray(plane.point_m), np.asarray(plane.normal))
            self._planes.append(
                self.server.scene.add_mesh_simple(
                    f"/fixtures/plane_{i}", verts, faces, color=(80, 160, 255), opacity=0.3, side="double"
                )
            )
        self._fixtures_shown = spec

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
        color = wall_color(snap.tip_outside_lesion_m)
        if color != self._wall_shown:
            self.lesion.color = color
            self._wall_shown = color
        self.show_fixtures()
        if float(np.linalg.norm(np.asarray(snap.target_m) - self._target_shown)) > 1e-6:
            self.target_marker.position = snap.target_m
            self._target_shown = np.array(snap.target_m, dtype=float)

    def add_trace_point(self, tip_m: FloatArray) -> None:
        """Keep ``tip_m`` for the trace (drawn at the next ``draw_trace``)."""
        self._trace.append(np.asarray(tip_m))

    def draw_trace(self) -> None:
        """Redraw ``/trace`` through the kept tip positions."""
        if len(self._trace) > 1:
            tr = np.array(self._trace)
            self.trace.points = np.stack([tr[:-1], tr[1:]], axis=1)
