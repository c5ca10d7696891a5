"""The patient anatomy: acetabular cup with screw holes and the osteolytic lesion behind it.

One source of truth for the entries (screw holes) and the lesion; the shipped scenario is made
from it (``assets/scenarios/make_seed_lesion.py``) and the scene draws it.

Frames: ``cup`` has its origin at the center of the cup's sphere and z along the dome's pole,
pointing into the pelvis (away from the joint). A hole at latitude λ (90° = the pole) and
longitude μ has the radial direction ``d = (cos λ cos μ, cos λ sin μ, sin λ)`` in the cup frame;
its axis into the body is ``d`` and its center (the RCM point) lies mid-shell at
``(R_outer − t/2) d``. ``T_world_cup`` places the cup so the opening faces the robot (up).

The lesion is an ellipsoid behind the primary hole; its boundary path is a teardrop curve
(smooth except for one sharp corner) drawn in a plane through the ellipsoid's center and
projected radially onto the ellipsoid's surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workstation.core.types import FloatArray


def _rot_x(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(a: float) -> FloatArray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class ScrewHole:
    """A screw hole of the cup: world center [m] and unit axis into the body."""

    name: str
    latitude_deg: float
    longitude_deg: float
    point_m: tuple[float, float, float]
    axis: tuple[float, float, float]


@dataclass(frozen=True)
class Anatomy:
    """Cup and lesion parameters (world = UR5 base frame, metres).

    Attributes:
        cup_center_m: center of the cup's sphere in the world.
        cup_tilt_deg: rotation of the cup frame about world x; at 0 the pole points straight down.
        cup_yaw_deg: rotation about world z applied after the tilt.
        cup_outer_diameter_m: 54 mm by default (48–66 mm in practice).
        cup_thickness_m: shell thickness.
        hole_diameter_m: 8 mm screw holes.
        holes_deg: (latitude, longitude) of each hole in the cup frame, a posterosuperior cluster.
        lesion_hole: index of the hole the lesion lies behind (the primary entry).
        lesion_center_depth_m: lesion center, this far along the primary hole's axis.
        lesion_semi_axes_m: ellipsoid semi-axes (a, b, c) along the lesion frame's x, y, z.
    """

    cup_center_m: tuple[float, float, float] = (0.45, 0.10, 0.12)
    cup_tilt_deg: float = 0.0
    cup_yaw_deg: float = 20.0
    cup_outer_diameter_m: float = 0.054
    cup_thickness_m: float = 0.004
    hole_diameter_m: float = 0.008
    holes_deg: tuple[tuple[float, float], ...] = ((75.0, 200.0), (58.0, 150.0), (58.0, 250.0))
    lesion_hole: int = 0
    lesion_center_depth_m: float = 0.058
    lesion_semi_axes_m: tuple[float, float, float] = (0.0175, 0.0145, 0.0115)
    path_plane_tilt_deg: float = 40.0

    # -- cup -----------------------------------------------------------------------------------
    @property
    def R_world_cup(self) -> FloatArray:
        """Rotation of the cup frame; z_cup = pole into the pelvis. Shape (3, 3)."""
        flip = np.diag([1.0, -1.0, -1.0])  # pole straight down at zero tilt
        return _rot_z(math.radians(self.cup_yaw_deg)) @ _rot_x(math.radians(self.cup_tilt_deg)) @ flip

    def holes(self) -> list[ScrewHole]:
        R = self.R_world_cup
        c = np.asarray(self.cup_center_m)
        r_mid = self.cup_outer_diameter_m / 2 - self.cup_thickness_m / 2
        out = []
        for i, (lat, lon) in enumerate(self.holes_deg):
            la, lo = math.radians(lat), math.radians(lon)
            d = R @ np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
            p = c + r_mid * d
            out.append(
                ScrewHole(
                    f"hole_{i + 1}",
                    lat,
                    lon,
                    (float(p[0]), float(p[1]), float(p[2])),
                    (float(d[0]), float(d[1]), float(d[2])),
                )
            )
        return out

    # -- lesion --------------------------------------------------------------------------------
    def lesion_frame(self) -> tuple[FloatArray, FloatArray]:
        """``(R_world_lesion, p_world_lesion)``: the ellipsoid's axes and center."""
        h = self.holes()[self.lesion_hole]
        n = np.asarray(h.axis)
        center = np.asarray(h.point_m) + self.lesion_center_depth_m * n
        # z_lesion along the hole axis, x_lesion horizontal-ish.
        ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(ref, n)
        x /= np.linalg.norm(x)
        y = np.cross(n, x)
        return np.column_stack([x, y, n]), center

    @property
    def lesion_volume_m3(self) -> float:
        a, b, c = self.lesion_semi_axes_m
        return 4.0 / 3.0 * math.pi * a * b * c

    def project_to_lesion(self, p_world: FloatArray) -> FloatArray:
        """Radial projection of points onto the lesion ellipsoid's surface. Shape (N, 3)."""
        R, c = self.lesion_frame()
        local = (np.atleast_2d(p_world) - c) @ R
        axes = np.asarray(self.lesion_semi_axes_m)
        scale = 1.0 / np.sqrt(np.sum((local / axes) ** 2, axis=1))
        return (local * scale[:, None]) @ R.T + c

    def lesion_boundary_path(self, n_points: int = 240) -> FloatArray:
        """Closed teardrop path on the lesion boundary with one sharp corner. Shape (N, 3).

        The teardrop ``(cos t − 1, sin t · |sin(t/2)|)``, ``t ∈ [0, 2π)``, has one non-smooth
        point: the 90° corner at t = 0 (the origin). It is drawn in a plane that does *not* pass
        through the lesion center (there a radial projection would flatten the corner): the
        plane perpendicular to a direction ``m`` tilted ``path_plane_tilt_deg`` from the hole
        axis, through the surface point along ``m``, and then projected radially onto the
        ellipsoid. The first point is the corner.
        """
        R, c = self.lesion_frame()
        tilt = math.radians(self.path_plane_tilt_deg)
        m = math.cos(tilt) * -R[:, 2] + math.sin(tilt) * R[:, 0]  # toward the entry, tilted
        u = np.cross(m, R[:, 1])
        u /= np.linalg.norm(u)
        w = np.cross(m, u)
        anchor = self.project_to_lesion(c + m)[0]
        t = np.linspace(0.0, 2 * math.pi, n_points, endpoint=False)
        size = 1.3 * min(self.lesion_semi_axes_m)
        x = (np.cos(t) - 1.0) * size
        y = np.sin(t) * np.abs(np.sin(t / 2)) * size
        # Corner on the near side, the teardrop's bulk toward the far side of the lesion.
        pts = anchor + np.outer(-x, u) + np.outer(y, w)
        return self.project_to_lesion(pts)


DEFAULT_ANATOMY = Anatomy()


@dataclass(frozen=True)
class LesionPath:
    """A planned tip path on the lesion, through one screw hole (world frame, SI units).

    Attributes:
        entry_point_m: center of the screw hole the path is planned through [m].
        points_m: waypoints [m]. Shape (N, 3).
        speed_m_s: tip speed along the path [m/s].
        closed: the path returns from the last waypoint to the first.
    """

    entry_point_m: tuple[float, float, float]
    points_m: FloatArray
    speed_m_s: float
    closed: bool


# -- picking --------------------------------------------------------------------------------------
def ray_hit_lesion(
    origin_m: FloatArray | tuple[float, float, float],
    direction: FloatArray | tuple[float, float, float],
    anatomy: Anatomy = DEFAULT_ANATOMY,
) -> FloatArray | None:
    """First point where the ray ``origin + t · direction`` (t ≥ 0) meets the lesion surface [m].

    Exact for the ellipsoid: in the lesion frame scaled by the semi-axes the surface is the unit
    sphere, and ``|o' + t d'|² = 1`` is a quadratic in t. None if the ray misses.
    """
    R, c = anatomy.lesion_frame()
    axes = np.asarray(anatomy.lesion_semi_axes_m)
    o = ((np.asarray(origin_m, dtype=float) - c) @ R) / axes
    d = (np.asarray(direction, dtype=float) @ R) / axes
    qa = float(d @ d)
    qb = 2.0 * float(o @ d)
    qc = float(o @ o) - 1.0
    disc = qb * qb - 4.0 * qa * qc
    if qa <= 0.0 or disc < 0.0:
        return None
    sq = math.sqrt(disc)
    for t in sorted(((-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa))):
        if t >= 0.0:
            return np.asarray(origin_m, dtype=float) + t * np.asarray(direction, dtype=float)
    return None
