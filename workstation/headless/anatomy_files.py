"""Anatomy from files: lesion and pelvis meshes (STL / PLY / OBJ, metres, world frame) read by trimesh.

Read here, above the control process (which imports no mesh library): the control process gets
the plain arrays as a ``core.surface.ClosedSurface``. A file that is missing, unreadable, empty,
not closed (``trimesh``'s watertight and winding checks, then ``ClosedSurface``'s own) or absurdly
large (a mesh in millimetres) is refused with one line (``AnatomyFileError``). ``--anatomy FILE``
takes a mesh (the lesion) or a JSON object with the scenario's ``lesion``, ``pelvis`` and
``fixtures`` keys (``load_anatomy``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from workstation.core import LESION_MAX_EXTENT_M, ClosedSurface, SurfaceError

#: File types read (trimesh's names).
MESH_SUFFIXES = (".stl", ".ply", ".obj")
#: Largest accepted pelvis mesh [m].
PELVIS_MAX_EXTENT_M = 0.4


class AnatomyFileError(ValueError):
    """An anatomy file that cannot be used; one line naming the file and why."""


def load_mesh(path: str | Path, name: str = "lesion mesh", max_extent_m: float = LESION_MAX_EXTENT_M) -> ClosedSurface:
    """A closed mesh file as a ``ClosedSurface`` (metres, world frame)."""
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise AnatomyFileError(f"{name} {p}: not a mesh file (expected {', '.join(MESH_SUFFIXES)})")
    if not p.is_file():
        raise AnatomyFileError(f"{name} {p}: file not found")
    try:
        mesh = trimesh.load(str(p), force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds for a broken file
        raise AnatomyFileError(f"{name} {p}: cannot read it ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise AnatomyFileError(f"{name} {p}: empty (no triangles)")
    faces = np.asarray(mesh.faces)
    if faces.size == 0:
        raise AnatomyFileError(f"{name} {p}: empty (no triangles)")
    if not mesh.is_watertight:
        raise AnatomyFileError(f"{name} {p}: not watertight (a closed surface is needed: fill its holes first)")
    if not mesh.is_winding_consistent:
        raise AnatomyFileError(f"{name} {p}: its faces are not consistently oriented")
    try:
        return ClosedSurface(np.asarray(mesh.vertices), faces, name=f"{name} {p.name}", max_extent_m=max_extent_m)
    except SurfaceError as exc:
        raise AnatomyFileError(str(exc)) from None


def load_anatomy(path: str | Path) -> dict[str, Any]:
    """``--anatomy FILE``: a mesh file (the lesion) or a JSON object of ``lesion``/``pelvis``/``fixtures``.

    Returns ``{"lesion": ClosedSurface | None, "pelvis": ClosedSurface | None, "fixtures": FixtureSpec | None}``.
    """
    from workstation.headless.scenario import AnatomyIn, ScenarioError

    p = Path(path)
    if p.suffix.lower() in MESH_SUFFIXES:
        return {"lesion": load_mesh(p), "pelvis": None, "fixtures": None}
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise AnatomyFileError(f"anatomy file {p}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AnatomyFileError(f"anatomy file {p}: cannot read it ({exc})") from None
    except json.JSONDecodeError as exc:
        raise AnatomyFileError(f"anatomy file {p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    try:
        anatomy = AnatomyIn.parse(data, p.parent)
        lesion, pelvis = anatomy.lesion_surface(), anatomy.pelvis_surface()
        return {"lesion": lesion, "pelvis": pelvis, "fixtures": anatomy.fixture_spec()}
    except ScenarioError as exc:
        raise AnatomyFileError(f"anatomy file {p}: {exc}") from None
