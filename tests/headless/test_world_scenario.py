"""The scenario's ``"world"``, ``entry.uncertainty_m`` and ``--world`` files: checked, one-line errors;
``workstation characterize`` and the direction-dependent ``calibrate`` from the command line."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from workstation.app.cli import main
from workstation.headless import ScenarioError, load_world, parse_scenario, parse_world
from workstation.kinematics import DirectionalSnakeModel, load_snake_model
from workstation.kinematics.world import REALISTIC

ROOT = Path(__file__).resolve().parents[2]
SEED = ROOT / "assets" / "scenarios" / "seed_lesion.json"
SEED_DATA = json.loads(SEED.read_text())


def with_world(world: object, **entry: float) -> dict:
    d = copy.deepcopy(SEED_DATA)
    d["world"] = world
    d["entry"].update(entry)
    return d


def test_the_issue_example_world_parses_with_its_units() -> None:
    example = {
        "seed": 3,
        "snake": {"hysteresis_m": 0.0003, "backlash_m": 0.00015, "stiffness_scale": 0.95},
        "arm": {"lag_s": 0.008, "joint_noise_rad": 1e-5, "dh_error_m": 0.0002, "dh_error_rad": 0.0003},
        "tool_mount": {"offset_m": [0.0003, -0.0002, 0.0004], "rotation_deg": [0.15, -0.1, 0.2]},
        "registration": {"offset_m": [-0.0004, 0.0003, 0.0002], "rotation_deg": [0.2, 0.3, -0.1]},
        "sensor": {"kind": "em", "noise_m": 0.00025, "rate_hz": 40, "latency_s": 0.02},
    }
    spec = parse_scenario(with_world(example)).world_spec()
    assert spec is not None
    assert spec.snake == REALISTIC.snake and spec.arm == REALISTIC.arm and spec.sensor == REALISTIC.sensor
    assert spec.tool_mount == REALISTIC.tool_mount and spec.registration == REALISTIC.registration
    assert parse_scenario(with_world("realistic")).world_spec() == REALISTIC
    assert parse_scenario(copy.deepcopy(SEED_DATA)).world_spec() is None


def test_a_preset_with_a_section_replaced() -> None:
    spec = parse_world({"preset": "realistic", "sensor": {"kind": "fbg", "noise_m": 1e-4, "rate_hz": 100}})
    assert spec.arm == REALISTIC.arm and spec.sensor.kind == "fbg" and spec.sensor.rate_hz == 100
    assert spec.name == "realistic (sensor changed)"


@pytest.mark.parametrize(
    ("world", "fragment"),
    [
        ({"snake": {"hysteresis": 0.001}}, "world.snake.hysteresis"),
        ({"arms": {}}, "world.arms"),
        ({"sensor": {"kind": "gps"}}, "world.sensor.kind"),
        ({"arm": {"lag_s": -0.01}}, "world.arm.lag_s"),
        ({"tool_mount": {"offset_m": [0.0, 0.0]}}, "world.tool_mount.offset_m"),
        ({"registration": {"rotation_deg": [9.0, 0.0, 0.0]}}, "rotation_deg must be within 5"),
        ({"snake": {"stiffness_scale": 3.0}}, "world.snake.stiffness_scale"),
        ("unreal", "unknown preset 'unreal'"),
        (7, "world"),
    ],
)
def test_a_bad_world_is_refused_in_one_line_naming_the_field(world: object, fragment: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(with_world(world))
    assert fragment in str(exc.value) and "\n" not in str(exc.value)


def test_an_uncertainty_that_leaves_no_tolerance_is_refused() -> None:
    with pytest.raises(ScenarioError, match="entry.uncertainty_m"):
        parse_scenario(with_world(None, uncertainty_m=0.001))
    assert parse_scenario(with_world(None, uncertainty_m=0.0003)).controller_settings().eps_m == pytest.approx(0.0007)


def test_load_world_takes_a_preset_a_world_file_or_a_scenario_with_one(tmp_path: Path) -> None:
    assert load_world("realistic") == REALISTIC
    f = tmp_path / "w.json"
    f.write_text(json.dumps({"seed": 9, "arm": {"lag_s": 0.01}}))
    assert load_world(f).seed == 9 and load_world(f).arm.lag_s == 0.01
    sc = tmp_path / "sc.json"
    sc.write_text(json.dumps(with_world({"seed": 4})))
    assert load_world(sc).seed == 4
    with pytest.raises(ScenarioError, match="world file not found"):
        load_world(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_world(tmp_path / "bad.json")


def test_simulate_cli_bad_world_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "sc.json"
    f.write_text(json.dumps(with_world({"sensor": {"kind": "em", "rate": 40}})))
    assert main(["simulate", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "world.sensor.rate" in err and "\n" not in err
    f.write_text(json.dumps(copy.deepcopy(SEED_DATA)))
    assert main(["simulate", str(f), "--compare-feedback", "--out", str(tmp_path / "o")]) == 2
    assert "no tip sensor" in capsys.readouterr().err
    f.write_text(json.dumps(with_world("realistic")))
    assert main(["simulate", str(f), "--record", "--out", str(tmp_path / "o")]) == 2
    assert "--record: a run in a world is not recorded yet" in capsys.readouterr().err


def test_characterize_then_calibrate_gives_a_direction_dependent_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = tmp_path / "snake.json"
    world.write_text(json.dumps({"seed": 2, "snake": {"hysteresis_m": 0.0004, "backlash_m": 0.0002}}))
    data = tmp_path / "char.csv"
    assert main(["characterize", "--world", str(world), "--out", str(data), "--points-per-mm", "3"]) == 0
    lines = [ln for ln in data.read_text().splitlines() if not ln.startswith("#")]
    assert lines[0] == "q_sdm_m,direction,tip_x_m,tip_y_m,tip_z_m"
    directions = {ln.split(",")[1] for ln in lines[1:]}
    assert directions == {"1", "-1"}
    model_path = tmp_path / "model.json"
    assert main(["calibrate", str(data), "--out", str(model_path)]) == 0
    out = capsys.readouterr().out
    assert "cable hysteresis" in out and "direction-dependent model" in out
    model = load_snake_model(model_path)
    assert isinstance(model, DirectionalSnakeModel)
    assert model.hysteresis.width_m == pytest.approx(0.0006, abs=0.00015)  # backlash + friction width
    one, directional = (float(x) for x in (model.meta["one_curve_rms_residual_mm"], model.meta["fit_rms_residual_mm"]))
    assert directional < 0.5 * one


def test_characterize_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["characterize", "--world", "nowhere.json", "--out", str(tmp_path / "c.csv")]) == 2
    assert "world file not found" in capsys.readouterr().err
    assert main(["characterize", "--world", "realistic", "--out", str(tmp_path / "c.csv"), "--noise-m", "1"]) == 2
    assert "--noise-m" in capsys.readouterr().err
    assert main(["characterize", "--world", "realistic", "--out", str(tmp_path / "no" / "c.csv")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_calibrate_refuses_direction_data_with_one_direction(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = ["q_sdm_m,direction,tip_x_m,tip_y_m,tip_z_m"]
    rows += [f"{q},1,{q},0.0,0.03" for q in np.linspace(0, 0.009, 60)]
    f = tmp_path / "up.csv"
    f.write_text("\n".join(rows) + "\n")
    assert main(["calibrate", str(f), "--out", str(tmp_path / "m.json")]) == 2
    assert "only one direction" in capsys.readouterr().err
