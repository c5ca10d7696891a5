"""Make ``irregular_lesion.stl`` and the scenario ``../scenarios/irregular_lesion.json`` that uses it.

The lesion stands for a segmented osteolytic lesion behind the cup's primary screw hole: a star-
shaped closed surface (an icosphere, 5120 faces, its radius in each direction that of an ellipsoid
times a smooth irregular factor) with one dent (a Gaussian depression of its lateral wall, the
bone bulging into the lesion: a concave wall). World frame, metres. Its lesion frame has z along
the hole's axis; it reaches from ~24 mm to ~68 mm beyond the hole, so its near part is closer to
the hole than the snake's length (reachable only with the RCM on the flexible part).

The scenario rasters a plane across the lesion at 52 mm depth, each line running 4 mm past the
wall on both sides (through the dent on one side) with the ``tip_in_lesion`` fixture on.
Run: ``python assets/lesions/make_irregular_lesion.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import trimesh

from workstation.core import DEFAULT_ANATOMY
from workstation.core.surface import ClosedSurface, icosphere

HERE = Path(__file__).resolve().parent
MESH = HERE / "irregular_lesion.stl"
SCENARIO = HERE.parent / "scenarios" / "irregular_lesion.json"

CENTER_DEPTH_M = 0.046
SEMI_AXES_M = (0.018, 0.015, 0.022)
#: The dent: direction in the lesion frame, relative depth and angular width.
DENT_DIRECTION = (1.0, 0.25, 0.27)
DENT_DEPTH = 0.30
DENT_WIDTH_RAD = 0.22
#: The raster: plane depth beyond the hole, line spacing, overshoot past the wall.
RASTER_DEPTH_M = 0.052
RASTER_LINES_Y_M = (-0.009, -0.005, -0.001, 0.003, 0.007)
OVERSHOOT_M = 0.004


def lesion_frame() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R_world_lesion, p_world_lesion, hole point)``: z along the primary hole's axis."""
    a = DEFAULT_ANATOMY
    R, _ = a.lesion_frame()
    hole = a.holes()[a.lesion_hole]
    r = np.asarray(hole.point_m)
    return R, r + CENTER_DEPTH_M * R[:, 2], r


def radius(u: np.ndarray) -> np.ndarray:
    """The lesion's radius [m] along unit directions ``u`` (N, 3) of the lesion frame."""
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    ax = np.asarray(SEMI_AXES_M)
    r_ell = 1.0 / np.sqrt(np.sum((u / ax) ** 2, axis=1))
    lon = np.arctan2(y, x)
    bumps = 1.0 + 0.07 * x * y * 4 + 0.06 * np.sin(3 * lon + 0.4) * (1 - z * z) + 0.05 * (z * z - 0.3) * x
    d = np.asarray(DENT_DIRECTION) / np.linalg.norm(DENT_DIRECTION)
    ang = np.arccos(np.clip(u @ d, -1.0, 1.0))
    dent = 1.0 - DENT_DEPTH * np.exp(-0.5 * (ang / DENT_WIDTH_RAD) ** 2)
    return r_ell * bumps * dent


def make_mesh() -> trimesh.Trimesh:
    V, F = icosphere(4)
    R, c, _ = lesion_frame()
    local = V * radius(V)[:, None]
    return trimesh.Trimesh(vertices=local @ R.T + c, faces=F, process=False)


def raster(surface: ClosedSurface) -> np.ndarray:
    """Boustrophedon lines across the lesion in the plane at ``RASTER_DEPTH_M``, 4 mm past the wall. (N, 3)."""
    R, _, r = lesion_frame()
    x_axis, y_axis, n = R[:, 0], R[:, 1], R[:, 2]
    xs = np.linspace(-0.04, 0.04, 1601)
    pts = []
    for i, y in enumerate(RASTER_LINES_Y_M):
        line = r + RASTER_DEPTH_M * n + y * y_axis + xs[:, None] * x_axis
        inside = xs[surface.signed_distance(line) < 0]
        lo, hi = inside.min() - OVERSHOOT_M, inside.max() + OVERSHOOT_M
        ends = (lo, hi) if i % 2 == 0 else (hi, lo)
        for x in ends:
            pts.append(r + RASTER_DEPTH_M * n + y * y_axis + x * x_axis)
    return np.array(pts)


def main() -> None:
    mesh = make_mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    MESH.write_bytes(trimesh.exchange.stl.export_stl(mesh))
    surface = ClosedSurface(mesh.vertices, mesh.faces)
    hole = DEFAULT_ANATOMY.holes()[DEFAULT_ANATOMY.lesion_hole]
    path = raster(surface)
    scenario = {
        "name": "irregular_lesion",
        "description": (
            f"A raster at {RASTER_DEPTH_M * 1e3:.0f} mm depth across an irregular {surface.volume_m3 * 1e6:.1f} cm^3 "
            f"lesion mesh with a concave dent, each line {OVERSHOOT_M * 1e3:.0f} mm past the wall; the tip_in_lesion "
            "fixture keeps the tip inside. 2 cm of shaft inside at the start, 5 mm/s, 125 Hz."
        ),
        "rate_hz": 125,
        "entry": {
            "point_m": [round(v, 6) for v in hole.point_m],
            "axis": [round(v, 6) for v in hole.axis],
            "insertion_m": 0.02,
        },
        "lesion": {"mesh": "../lesions/" + MESH.name},
        "fixtures": {"tip_in_lesion": {"margin_m": 0.0003}},
        "path_m": [[round(float(v), 6) for v in p] for p in path],
        "speed_m_s": 0.005,
        "closed": False,
    }
    SCENARIO.write_text(json.dumps(scenario, indent=1) + "\n")
    print(
        f"wrote {MESH} ({len(mesh.faces)} faces, {surface.volume_m3 * 1e6:.1f} cm^3, "
        f"{math.ceil(surface.extent_m * 1e3)} mm across) and {SCENARIO} ({len(path)} path points)"
    )


if __name__ == "__main__":
    main()
