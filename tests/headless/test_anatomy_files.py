"""Anatomy from files: the scenario's ``lesion`` / ``pelvis`` / ``fixtures`` keys and ``--anatomy``
files, read by trimesh (STL, PLY, OBJ), refused in one line when unusable."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from workstation.core import anatomy_lesion
from workstation.headless.anatomy_files import AnatomyFileError, load_anatomy, load_mesh
from workstation.headless.scenario import ScenarioError, load_scenario, parse_scenario

ASSETS = Path(__file__).resolve().parents[2] / "assets"
SEED = json.loads((ASSETS / "scenarios" / "seed_lesion.json").read_text())


def _box(tmp_path: Path, name: str, scale: float = 1.0, drop: int = 0) -> Path:
    mesh = trimesh.creation.box(extents=(0.02 * scale, 0.03 * scale, 0.01 * scale))
    if drop:
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:-drop], process=False)
    path = tmp_path / name
    mesh.export(path)
    return path


def _write(tmp_path: Path, data: dict) -> Path:
    p = tmp_path / "scenario.json"
    p.write_text(json.dumps(data))
    return p


def test_shipped_irregular_lesion_scenario_loads_its_mesh() -> None:
    sc = load_scenario(ASSETS / "scenarios" / "irregular_lesion.json")
    lesion = sc.lesion_surface()
    assert len(lesion.faces) == 5120
    assert 20e-6 < lesion.volume_m3 < 30e-6
    assert sc.fixture_spec().tip_in_lesion_m == pytest.approx(3e-4)
    # The raster's turns lie outside the wall, its lines cross the lesion.
    assert np.all(lesion.signed_distance(sc.path_array()) > 2e-3)


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj"])
def test_mesh_formats_and_relative_paths(tmp_path: Path, suffix: str) -> None:
    _box(tmp_path, "lesion" + suffix)
    data = copy.deepcopy(SEED)
    data["lesion"] = {"mesh": "lesion" + suffix}
    sc = load_scenario(_write(tmp_path, data))
    assert sc.lesion_surface().volume_m3 == pytest.approx(6e-6)


def test_ellipsoid_lesion_and_the_default(tmp_path: Path) -> None:
    data = copy.deepcopy(SEED)
    data["lesion"] = {
        "ellipsoid": {"center_m": [0.4, 0.1, 0.05], "semi_axes_m": [0.01, 0.02, 0.015], "rotation_deg": [0, 0, 90]}
    }
    les = parse_scenario(data).lesion_surface()
    assert les.volume_m3 == pytest.approx(4 / 3 * math.pi * 0.01 * 0.02 * 0.015, rel=5e-3)  # the facets: 0.2 % inside
    # Turned 90° about z: its 20 mm axis now along world x.
    assert les.hi_m[0] - les.lo_m[0] == pytest.approx(0.04, rel=1e-6)
    default = parse_scenario(copy.deepcopy(SEED)).lesion_surface()
    assert default.volume_m3 == pytest.approx(anatomy_lesion().volume_m3)


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda d: _box(d, "open.stl", drop=2), "not watertight"),
        (lambda d: _box(d, "mm.stl", scale=1000.0), "millimetres"),
        (lambda d: (d / "empty.stl").write_bytes(b"") or d / "empty.stl", "empty|cannot read"),
        (lambda d: d / "missing.stl", "file not found"),
        (lambda d: (d / "lesion.txt").write_text("x") or d / "lesion.txt", "not a mesh file"),
    ],
)
def test_unusable_meshes_are_refused_in_one_line(tmp_path: Path, make, fragment: str) -> None:
    path = make(tmp_path)
    data = copy.deepcopy(SEED)
    data["lesion"] = {"mesh": str(path)}
    with pytest.raises(ScenarioError, match=fragment) as info:
        load_scenario(_write(tmp_path, data))
    assert "\n" not in str(info.value)
    assert str(info.value).startswith("lesion.mesh")


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("lesion", {"mesh": "a.stl", "ellipsoid": {"center_m": [0, 0, 0], "semi_axes_m": [0.01] * 3}}, "either"),
        ("lesion", {}, "either"),
        ("lesion", {"mesh_file": "a.stl"}, r"lesion\.mesh_file: unknown field"),
        ("fixtures", {"tip_in_lesion": {"margin": 0.001}}, r"fixtures\.tip_in_lesion\.margin: unknown field"),
        ("fixtures", {"tip_in_lesion": {"margin_m": -0.001}}, r"fixtures\.tip_in_lesion\.margin_m"),
        ("fixtures", {"planes": [{"point_m": [0, 0, 0], "normal": [0, 0, 0]}]}, "planes.normal"),
        ("fixtures", {"walls": []}, r"fixtures\.walls: unknown field"),
        ("pelvis", {"mesh": ""}, r"pelvis\.mesh"),
    ],
)
def test_bad_anatomy_keys_name_the_field(key: str, value: object, fragment: str) -> None:
    data = copy.deepcopy(SEED)
    data[key] = value
    with pytest.raises(ScenarioError, match=fragment):
        parse_scenario(data)


def test_anatomy_file_for_serve(tmp_path: Path) -> None:
    mesh = _box(tmp_path, "lesion.ply")
    assert load_anatomy(mesh)["lesion"].volume_m3 == pytest.approx(6e-6)
    _box(tmp_path, "pelvis.stl", scale=5.0)
    f = tmp_path / "anatomy.json"
    f.write_text(
        json.dumps(
            {
                "lesion": {"mesh": "lesion.ply"},
                "pelvis": {"mesh": "pelvis.stl"},
                "fixtures": {"planes": [{"point_m": [0, 0, 0], "normal": [0, 0, 1]}]},
            }
        )
    )
    out = load_anatomy(f)
    assert out["pelvis"].volume_m3 == pytest.approx(6e-6 * 125)
    assert out["fixtures"].names() == ["planes[0]"]
    f.write_text(json.dumps({"lesion": {"mesh": "lesion.ply"}, "entry": {}}))
    with pytest.raises(AnatomyFileError, match=r"entry: unknown field"):
        load_anatomy(f)
    with pytest.raises(AnatomyFileError, match="not watertight"):
        load_mesh(_box(tmp_path, "open.obj", drop=1))
