"""Calibration: fitting SnakeModel to characterization data from the plant."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from workstation.kinematics.calibration import (
    CharacterizationData,
    calibrate_main,
    fit_data,
    load_characterization,
)
from workstation.kinematics.snake import SnakeModel, load_default
from workstation.kinematics.snake_physics import SnakePlant

REPO = Path(__file__).resolve().parents[2]
SHIPPED_CSV = REPO / "assets" / "snake" / "characterization.csv"
Q_MAX = 0.009


def _generator():  # the asset script, imported as a module
    spec = importlib.util.spec_from_file_location(
        "make_characterization", REPO / "assets" / "snake" / "make_characterization.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def plant() -> SnakePlant:
    return SnakePlant()


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2)))


def test_fit_recovers_plant_on_heldout_q(plant: SnakePlant) -> None:
    rows = _generator().generate(n_samples=300, noise_m=1e-4, seed=7, plant=plant)
    data = CharacterizationData(rows[:, 0], rows[:, 2], rows[:, 3], rows[:, 4])
    model, report = fit_data(data)
    # q values never in the training sweep.
    q_test = np.random.default_rng(11).uniform(0.0, Q_MAX, 400)
    err = np.array([np.linalg.norm(model.tip_vector(q) - plant.tip(q)) for q in q_test]) * 1e3
    assert _rms(err) < 0.06
    assert err.max() < 0.25
    # The residual is the measurement noise: 0.1 mm per axis → √3 · 0.1 mm in 3-D.
    assert 0.14 < report.rms_residual_mm < 0.21
    assert 2 <= report.order <= 8
    assert set(report.heldout_rms_mm) == set(range(2, 9))
    assert report.heldout_rms_mm[report.order] <= 1.02 * min(report.heldout_rms_mm.values())
    assert model.meta["fit_rms_residual_mm"] == pytest.approx(report.rms_residual_mm)
    assert model.meta["heldout_rms_mm"][str(report.order)] == report.heldout_rms_mm[report.order]


def test_shipped_model_reproduces_shipped_csv() -> None:
    model = load_default()
    data = load_characterization(SHIPPED_CSV)
    tips = np.array([model.tip_vector(q) for q in data.q_sdm_m])
    meas = np.column_stack([data.tip_x_m, data.tip_y_m, data.tip_z_m])
    err_mm = np.linalg.norm(tips - meas, axis=1) * 1e3
    assert _rms(err_mm) < 0.2
    assert model.meta["n_samples"] == len(data)


def test_shipped_model_close_to_plant(plant: SnakePlant) -> None:
    model = load_default()
    q = np.linspace(0.0, Q_MAX, 901)
    err = np.array([np.linalg.norm(model.tip_vector(v) - plant.tip(v)) for v in q]) * 1e3
    assert _rms(err) < 0.05
    assert err.max() < 0.2


def test_shipped_csv_is_reproducible(tmp_path: Path) -> None:
    gen = _generator()
    out = tmp_path / "c.csv"
    assert gen.main(["--out", str(out)]) == 0
    assert out.read_text() == SHIPPED_CSV.read_text()


def test_calibrate_main_writes_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "model.json"
    assert calibrate_main(str(SHIPPED_CSV), str(out)) == 0
    printed = capsys.readouterr().out
    assert "chosen n" in printed and "RMS" in printed
    model = SnakeModel.load(out)
    assert model.order == load_default().order


def _write(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


GOOD_ROWS = [f"{q:.6g},0.5,0.01,0.0,0.03" for q in np.linspace(0.0, Q_MAX, 30)]


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("missing_file", "not found"),
        ("missing_column", "tip_z_m"),
        ("nan", "not a finite number"),
        ("text", "not a finite number"),
        ("few_rows", "only 5 data rows"),
        ("q_range", "q_sdm_m must lie in"),
        ("narrow", "covers only"),
        ("empty", "no header"),
    ],
)
def test_calibrate_main_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str, needle: str) -> None:
    header = "q_sdm_m,l_hat,tip_x_m,tip_y_m,tip_z_m"
    path = tmp_path / f"{case}.csv"
    if case == "missing_column":
        _write(path, "q_sdm_m,l_hat,tip_x_m,tip_y_m", [r.rsplit(",", 1)[0] for r in GOOD_ROWS])
    elif case == "nan":
        _write(path, header, [*GOOD_ROWS[:10], "0.004,0.5,nan,0,0.03", *GOOD_ROWS[10:]])
    elif case == "text":
        _write(path, header, [*GOOD_ROWS, "0.004,0.5,0.01,oops,0.03"])
    elif case == "few_rows":
        _write(path, header, GOOD_ROWS[::7][:5])
    elif case == "q_range":
        _write(path, header, [*GOOD_ROWS, "0.02,0.5,0.01,0,0.03"])
    elif case == "narrow":
        _write(path, header, [f"{q:.6g},0.5,0.01,0,0.03" for q in np.linspace(0, 0.002, 30)])
    elif case == "empty":
        path.write_text("# only a comment\n")
    out = tmp_path / "out.json"
    assert calibrate_main(str(path), str(out)) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("error: ")
    assert needle in lines[0]
    assert "Traceback" not in captured.err
    assert not out.exists()
