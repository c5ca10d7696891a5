"""Study files: validated where they enter (unknown keys refused, one-line errors, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from workstation.headless import SEED_SCENARIO
from workstation.studies import StudyError, load_study, parse_study

REACH = {"kind": "reach", "reach": {"holes": "all", "insertion_m": [0.03, 0.04], "voxel_m": 0.003}}


def _err(data: dict, base: Path | str = ".") -> str:
    with pytest.raises(StudyError) as info:
        parse_study(data, base)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_a_valid_reach_study_parses_with_its_defaults() -> None:
    st = parse_study(REACH)
    assert st.kind == "reach" and st.reach is not None
    assert st.reach.hole_names() == ["hole_1", "hole_2", "hole_3"]
    assert st.reach.speed_m_s == 0.005 and st.reach.settings().entry_cone_deg == 45.0


def test_unknown_and_misspelt_keys_are_refused_with_a_guess() -> None:
    assert _err({**REACH, "kinds": 1}) == "kinds: unknown field (did you mean 'kind'?)"
    bad = {"kind": "reach", "reach": {**REACH["reach"], "voxel": 0.003}}
    assert _err(bad).startswith("reach.voxel: unknown field")
    assert "did you mean 'voxel_m'" in _err(bad)


@pytest.mark.parametrize(
    ("patch", "expect"),
    [
        ({"holes": ["hole_9"]}, "reach.holes: no screw hole named 'hole_9'"),
        ({"holes": ["hole1"]}, "did you mean 'hole_1'?"),
        ({"insertion_m": [0.2]}, "reach.insertion_m: 0.2 m is outside the straight shaft's usable range"),
        ({"insertion_m": [0.04, 0.04]}, "lists a depth twice"),
        ({"voxel_m": 0.0}, "reach.voxel_m: Input should be greater than or equal to 0.0005"),
        ({"voxel_m": float("nan")}, "reach.voxel_m"),
        ({"controller": {"entry_cone_deg": 200}}, "reach.controller: entry_cone_deg: must be in [5, 80] degrees"),
        ({"controller": {"entry_cone": 20}}, "reach.controller: entry_cone: unknown field"),
        ({"speed_m_s": 0.05}, "reach.speed_m_s: Input should be less than or equal to 0.018"),
    ],
)
def test_bad_reach_values_name_the_field(patch: dict, expect: str) -> None:
    assert expect in _err({"kind": "reach", "reach": {**REACH["reach"], **patch}})


def test_the_kind_needs_its_table_and_a_known_name() -> None:
    assert "needs a [reach] table" in _err({"kind": "reach"})
    assert _err({"kind": "sweep"}).startswith("kind: Input should be 'reach' or 'robustness'")
    assert "missing required field" in _err({"reach": REACH["reach"]})


def test_robustness_scenarios_resolve_against_the_study_file(tmp_path: Path) -> None:
    (tmp_path / "s.json").write_text(SEED_SCENARIO.read_text())
    st = parse_study({"kind": "robustness", "robustness": {"scenarios": ["s.json", "random"], "runs": 1}}, tmp_path)
    labels = [label for label, _ in st.scenario_sources()]
    assert labels == ["seed_lesion", "random"]
    msg = _err({"kind": "robustness", "robustness": {"scenarios": ["missing.json"]}}, tmp_path)
    assert msg.startswith("robustness.scenarios[0]: scenario file not found")
    (tmp_path / "bad.json").write_text(json.dumps({"name": "x"}))
    assert "robustness.scenarios[0]:" in _err(
        {"kind": "robustness", "robustness": {"scenarios": ["bad.json"]}}, tmp_path
    )


def test_identical_runs_are_refused_and_sensors_come_with_worlds(tmp_path: Path) -> None:
    (tmp_path / "s.json").write_text(SEED_SCENARIO.read_text())
    msg = _err({"kind": "robustness", "robustness": {"scenarios": ["s.json"], "runs": 5}}, tmp_path)
    assert msg.startswith("robustness.runs: the 5 runs of s.json would all be the same")
    st = parse_study(
        {"kind": "robustness", "robustness": {"scenarios": ["random"], "sensors": ["none", "em"], "world": "realistic"}}
    )
    assert st.robustness is not None and st.robustness.sensors == ["none", "em"]  # worlds carry the sensors
    assert "unknown sensor 'gps'" in _err(
        {"kind": "robustness", "robustness": {"scenarios": ["random"], "sensors": ["gps"]}}
    )


def test_load_study_reads_toml_and_names_the_study_after_its_file(tmp_path: Path) -> None:
    p = tmp_path / "plan_a.toml"
    p.write_text('kind = "reach"\n[reach]\ninsertion_m = [0.04]\nvoxel_m = 0.004\n')
    assert load_study(p).name == "plan_a"
    p.write_text('kind = "reach"\n[reach\n')
    with pytest.raises(StudyError, match=r"not valid TOML"):
        load_study(p)
    with pytest.raises(StudyError, match=r"study file not found"):
        load_study(tmp_path / "nope.toml")


def test_the_shipped_studies_are_valid() -> None:
    root = Path(__file__).resolve().parents[2] / "assets" / "studies"
    names = sorted(p.name for p in root.glob("*.toml"))
    assert "reach.toml" in names
    for p in root.glob("*.toml"):
        load_study(p)


def test_sweep_with_a_bad_study_exits_2_with_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('kind = "reach"\n[reach]\ninsertion_m = [0.04]\nvoxel_m = 0.004\ncolour = 1\n')
    out = subprocess.run(
        [sys.executable, "-m", "workstation", "sweep", str(p), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == "error: reach.colour: unknown field"
    assert not (tmp_path / "o").exists()


def test_the_cli_does_not_load_ray_unless_it_sweeps() -> None:
    """``workstation --help``, ``serve`` and ``simulate`` stay fast: Ray and Arrow load only in ``sweep``."""
    code = (
        "import sys; from workstation.app.cli import build_parser; build_parser();"
        "import workstation.app.serve, workstation.headless.simulate;"
        "print(sorted(m for m in ('ray', 'pyarrow') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
