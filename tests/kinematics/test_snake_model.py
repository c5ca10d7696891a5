"""The fitted snake model class: derivatives and persistence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from workstation.kinematics.snake import SnakeModel, SnakeModelError, load_default

Q_MAX = 0.009


@pytest.fixture(scope="module")
def model() -> SnakeModel:
    return load_default()


def _synthetic() -> SnakeModel:
    return SnakeModel(
        beta_m=(0.025, 0.021, 0.017, 0.009, 0.003, 0.0),
        sines=((0.03, 60.0, 1.2), (0.004, 150.0, -0.3), (0.001, 300.0, 2.0)),
    )


@pytest.mark.parametrize("which", ["shipped", "synthetic"])
def test_derivatives_match_finite_differences(model: SnakeModel, which: str) -> None:
    m = model if which == "shipped" else _synthetic()
    h = 1e-7
    for q in np.linspace(h, Q_MAX - h, 97):
        px, pz, dpx, dpz = m.tip(float(q))
        xp, zp, _, _ = m.tip(float(q) + h)
        xm, zm, _, _ = m.tip(float(q) - h)
        assert dpx == pytest.approx((xp - xm) / (2 * h), rel=1e-6, abs=1e-9)
        assert dpz == pytest.approx((zp - zm) / (2 * h), rel=1e-6, abs=1e-9)


def test_bernstein_endpoints(model: SnakeModel) -> None:
    # t = 1 at q = 0 → p_x = β_n; t = 0 at q = q_max → p_x = β_0.
    assert model.tip(0.0)[0] == pytest.approx(model.beta_m[-1], abs=1e-15)
    assert model.tip(Q_MAX)[0] == pytest.approx(model.beta_m[0], abs=1e-15)


def test_tip_vector_shape(model: SnakeModel) -> None:
    v = model.tip_vector(0.004)
    assert v.shape == (3,)
    assert v[1] == 0.0


def test_save_load_round_trip(tmp_path: Path, model: SnakeModel) -> None:
    path = tmp_path / "m.json"
    model.save(path)
    again = SnakeModel.load(path)
    assert again == model
    assert again.meta == model.meta
    for q in np.linspace(0.0, Q_MAX, 11):
        assert again.tip(float(q)) == model.tip(float(q))


@pytest.mark.parametrize(
    "content",
    [
        "not json {",
        "[1, 2, 3]",
        json.dumps({"model": "constant-curvature"}),
        json.dumps({"model": "bernstein-sines", "sines": []}),
        json.dumps({"model": "bernstein-sines", "beta_m": [0.0, 0.01], "sines": [{"a_m": 1}]}),
        json.dumps({"model": "bernstein-sines", "beta_m": ["x", 0.01], "sines": []}),
        json.dumps({"model": "bernstein-sines", "beta_m": [0.01], "sines": []}),
        json.dumps(
            {
                "model": "bernstein-sines",
                "beta_m": [0.0, 0.01],
                "sines": [{"a_m": 1.0, "b_rad_per_m": 1.0, "c_rad": 0.0}],
                "q_max_m": -1.0,
            }
        ),
    ],
)
def test_malformed_files_raise(tmp_path: Path, content: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(SnakeModelError):
        SnakeModel.load(path)


def test_missing_file_raises(tmp_path: Path) -> None:
    with pytest.raises(SnakeModelError, match="not found"):
        SnakeModel.load(tmp_path / "missing.json")
