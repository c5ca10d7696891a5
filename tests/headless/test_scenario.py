"""Scenario files: one-line ``ScenarioError``\\s naming the field, and the CLI's one-line errors."""

from __future__ import annotations

import copy
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from workstation.app import cli
from workstation.headless import simulate
from workstation.headless.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
SEED = ROOT / "assets" / "scenarios" / "seed_lesion.json"
SEED_DATA: dict[str, Any] = json.loads(SEED.read_text())


def _seed() -> dict[str, Any]:
    return copy.deepcopy(SEED_DATA)


def _error(data: Any) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    msg = str(info.value)
    assert msg and "\n" not in msg, msg
    return msg


def _write(tmp_path: Path, data: Any, name: str = "bad.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data))  # allow_nan: NaN / Infinity become JSON literals
    return p


def test_seed_scenario_loads() -> None:
    sc = load_scenario(SEED)
    assert sc.name == "seed_lesion" and sc.rate_hz == 125 and sc.closed
    assert np.linalg.norm(sc.entry.axis) == pytest.approx(1.0, abs=1e-15)
    assert sc.path_array().shape == (len(SEED_DATA["path_m"]), 3)
    assert sc.controller_settings().eps_m == 1e-3


def test_axis_is_normalized() -> None:
    d = _seed()
    d["entry"]["axis"] = [0.0, 0.0, -5.0]
    assert parse_scenario(d).entry.axis == [0.0, 0.0, -1.0]


def _drop(key: str):
    def f(d: dict) -> None:
        d.pop(key)

    return f


def _shift_x(dx: float):
    """Move the entry and the whole path by dx along world x (the tool could still reach the path)."""

    def f(d: dict) -> None:
        d["entry"]["point_m"][0] += dx
        for p in d["path_m"]:
            p[0] += dx

    return f


def _set(path: str, value: Any):
    def f(d: dict) -> None:
        *head, last = path.split(".")
        target = d
        for k in head:
            target = target[int(k)] if isinstance(target, list) else target[k]
        if isinstance(target, list):
            target[int(last)] = value
        else:
            target[last] = value

    return f


CASES = [
    ("missing entry", _drop("entry"), r"^entry: missing required field"),
    ("missing path", _drop("path_m"), r"^path_m: missing required field"),
    ("unknown extra field", _set("spead_m_s", 0.005), r"^spead_m_s: unknown field"),
    ("misspelt optional field", _set("clossed", True), r"^clossed: unknown field"),
    ("unknown entry field", _set("entry.insertion", 0.04), r"^entry\.insertion: unknown field"),
    ("NaN in path", _set("path_m.3.1", float("nan")), r"^path_m: point 3 .* not finite"),
    ("Infinity in entry point", _set("entry.point_m.1", float("inf")), r"^entry\.point_m: .*finite"),
    ("zero axis", _set("entry.axis", [0.0, 0.0, 0.0]), r"^entry\.axis: .*zero"),
    ("short vector", _set("entry.point_m", [0.4, 0.1]), r"^entry\.point_m: .*3 items"),
    ("long path point", _set("path_m.2", [0.4, 0.1, 0.0, 1.0]), r"^path_m\.2: .*3 items"),
    ("empty path", _set("path_m", []), r"^path_m: .*at least 2"),
    ("rate too low", _set("rate_hz", 5), r"^rate_hz: "),
    ("rate too high", _set("rate_hz", 5000), r"^rate_hz: "),
    ("speed above tip speed limit", _set("speed_m_s", 0.03), r"^speed_m_s: .*controller\.tip_speed_max_m_s"),
    (
        "speed above lowered limit",
        _set("controller", {"tip_speed_max_m_s": 0.004}),
        r"^speed_m_s: .*tip_speed_max_m_s",
    ),
    ("bad eps override", _set("controller", {"eps_m": 0.1}), r"^controller\.eps_m: "),
    ("bad sides override", _set("controller", {"polygon_sides": 2}), r"^controller\.polygon_sides: "),
    ("unknown controller field", _set("controller", {"eps": 0.001}), r"^controller\.eps: unknown field"),
    ("insertion too deep", _set("entry.insertion_m", 0.5), r"^entry\.insertion_m: "),
    ("two pivot poses", _set("entry.pivot_poses", 2), r"^entry\.pivot_poses: .*at least 3"),
    ("pivot tilt too large", _set("entry.pivot_tilt_deg", 60), r"^entry\.pivot_tilt_deg: "),
    ("misspelt pivot field", _set("entry.pivot_pose", 6), r"^entry\.pivot_pose: unknown field"),
    ("name empty", _set("name", ""), r"^name: "),
]


@pytest.mark.parametrize(("label", "mutate", "pattern"), CASES, ids=[c[0] for c in CASES])
def test_bad_scenario_names_the_field(label: str, mutate, pattern: str) -> None:
    d = _seed()
    mutate(d)
    msg = _error(d)
    assert re.search(pattern, msg), msg


def test_misspelt_required_field_is_named() -> None:
    d = _seed()
    d["spead_m_s"] = d.pop("speed_m_s")
    msg = _error(d)
    assert "spead_m_s" in msg and "unknown field" in msg


def test_misspelt_required_field_names_the_likely_intent() -> None:
    d = _seed()
    d["spead_m_s"] = d.pop("speed_m_s")
    assert _error(d).startswith("spead_m_s: unknown field (did you mean 'speed_m_s'?)")


def test_top_level_not_an_object() -> None:
    msg = _error([1, 2, 3])
    assert "(top level)" in msg


def test_nan_literal_in_file(tmp_path: Path) -> None:
    d = _seed()
    d["path_m"][3][1] = float("nan")
    p = _write(tmp_path, d)
    assert "NaN" in p.read_text()
    with pytest.raises(ScenarioError, match=r"^path_m: point 3"):
        load_scenario(p)


def test_infinity_literal_in_file(tmp_path: Path) -> None:
    d = _seed()
    d["entry"]["point_m"][0] = float("inf")
    p = _write(tmp_path, d)
    assert "Infinity" in p.read_text()
    with pytest.raises(ScenarioError, match=r"^entry\.point_m: "):
        load_scenario(p)


def test_invalid_json(tmp_path: Path) -> None:
    p = tmp_path / "broken.json"
    p.write_text('{"name": "x",\n "rate_hz": }')
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "not valid JSON" in msg and "line 2" in msg and "\n" not in msg


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nope.json"
    with pytest.raises(ScenarioError, match="not found") as info:
        load_scenario(p)
    assert str(p) in str(info.value)


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------------
# CLI


def _one_error_line(err: str) -> str:
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    ("label", "mutate", "fragment"),
    [
        ("missing entry", _drop("entry"), "entry: missing required field"),
        ("zero axis", _set("entry.axis", [0.0, 0.0, 0.0]), "entry.axis"),
        ("bad override", _set("controller", {"eps_m": 0.1}), "controller.eps_m"),
        ("entry out of the arm's reach", _shift_x(0.9), "error: entry: "),
        ("NaN speed", _set("speed_m_s", float("nan")), "speed_m_s"),
        ("infinite insertion", _set("entry.insertion_m", float("inf")), "entry.insertion_m"),
    ],
)
def test_cli_bad_scenario_prints_one_error_line(tmp_path: Path, capsys, label: str, mutate, fragment: str) -> None:
    d = _seed()
    mutate(d)
    rc = cli.main(["simulate", str(_write(tmp_path, d))])
    out, err = capsys.readouterr()
    assert rc != 0
    assert fragment in _one_error_line(err)
    assert out == ""


def test_cli_missing_and_broken_files(tmp_path: Path, capsys) -> None:
    rc = cli.main(["simulate", str(tmp_path / "absent.json")])
    assert rc != 0 and "not found" in _one_error_line(capsys.readouterr().err)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    rc = cli.main(["simulate", str(broken)])
    assert rc != 0 and "not valid JSON" in _one_error_line(capsys.readouterr().err)


def test_cli_subprocess_bad_scenario(tmp_path: Path) -> None:
    d = _seed()
    d["path_m"][0][0] = float("nan")
    bad = _write(tmp_path, d, "BAD.json")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "workstation", "simulate", str(bad)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "path_m" in _one_error_line(proc.stderr)
    assert proc.stdout == ""


# ---------------------------------------------------------------------------------------------
# Unreachable path points: rejected before any motion


def _unreachable_scenario() -> tuple[dict[str, Any], list[float]]:
    d = _seed()
    r = np.array(d["entry"]["point_m"])
    n = np.array(d["entry"]["axis"])
    far = (r + 0.3 * n).tolist()
    d["path_m"][3] = far
    return d, far


def test_unreachable_point_fails_before_motion(monkeypatch) -> None:
    d, far = _unreachable_scenario()
    sc = parse_scenario(d)  # valid as a file; only the workspace check rejects it

    def no_motion(*_a, **_k):
        raise AssertionError("docking or control started for an unreachable path")

    monkeypatch.setattr(simulate, "dock", no_motion)
    monkeypatch.setattr(simulate, "Controller", no_motion)
    with pytest.raises(simulate.SimulationError) as info:
        simulate.run(sc)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("1 path point(s) out of reach")
    assert "path_m[3]" in msg
    assert f"({far[0]:.4f}, {far[1]:.4f}, {far[2]:.4f}) m" in msg
    assert "beyond" in msg


def test_cli_unreachable_point_one_line(tmp_path: Path, capsys) -> None:
    d, far = _unreachable_scenario()
    rc = cli.main(["simulate", str(_write(tmp_path, d)), "--out", str(tmp_path / "out")])
    line = _one_error_line(capsys.readouterr().err)
    assert rc != 0
    assert "path_m[3]" in line and f"{far[0]:.4f}" in line
    assert not (tmp_path / "out" / "frames.csv").exists()
