"""``simulate``'s coverage: the ``coverage`` column appended to frames.csv (the columns before it as
they were), its final value in summary.json, the grid in coverage.npz, and ``report``'s coverage.png."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from scipy.spatial import cKDTree

from workstation.core import COVERAGE_COLUMN, FRAME_COLUMNS, CoverageGrid, anatomy_lesion
from workstation.headless import simulate
from workstation.headless.scenario import load_scenario
from workstation.recording import write_report

SEED = Path(__file__).resolve().parents[2] / "assets" / "scenarios" / "seed_lesion.json"


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("coverage_run")
    simulate.run(load_scenario(SEED), folder)
    return folder


def test_the_column_is_appended_and_grows(out: Path) -> None:
    with (out / "frames.csv").open(newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == (*FRAME_COLUMNS, COVERAGE_COLUMN)  # appended after every column there was
    cov = np.array([float(r[-1]) for r in rows[1:]])
    assert cov[0] == 0.0  # the docked tip is 5.5 mm beyond the lesion: more than the 2 mm radius
    assert np.all(np.diff(cov) >= 0) and cov[-1] > 0.03
    summary = json.loads((out / "summary.json").read_text())
    assert summary["coverage_final"] == cov[-1]
    # The grid at the end: the same share; every covered voxel within the radius of the plant tip's path.
    with np.load(out / "coverage.npz") as z:
        inside, covered, radius, voxel = z["inside"], z["covered"], float(z["radius_m"]), float(z["voxel_m"])
        origin = z["origin_m"]
    assert (radius, voxel) == (0.002, 0.001)
    assert covered.sum() / inside.sum() == pytest.approx(cov[-1], abs=1e-15) and not np.any(covered & ~inside)
    grid = CoverageGrid(anatomy_lesion())
    assert np.array_equal(grid.inside, inside) and np.allclose(grid.origin_m, origin)
    tips = np.array([[float(r[rows[0].index(f"tip_{a}_m")]) for a in "xyz"] for r in rows[1:]])
    d, _ = cKDTree(tips).query(grid.centres_m(covered))
    steps = np.linalg.norm(np.diff(tips, axis=0), axis=1).max()
    assert d.max() <= radius + steps / 2 + 1e-9
    # ... and every inside voxel that close to a tip point is covered
    d_all, _ = cKDTree(tips).query(grid.centres_m(inside & ~covered))
    assert d_all.min() > radius


def test_the_report_draws_coverage(out: Path, tmp_path: Path) -> None:
    rep = write_report(out, tmp_path / "report")
    png = tmp_path / "report" / "coverage.png"
    assert png in rep.figures
    img = mpimg.imread(png)
    assert img.shape[0] >= 300 and img.shape[1] >= 1000  # three panels: over time and two projections
    rgb = img[..., :3].reshape(-1, 3)
    assert np.any((rgb[:, 1] > 0.35) & (rgb[:, 0] < 0.2) & (rgb[:, 2] < 0.35))  # swept (green) columns drawn
    assert np.any((rgb[:, 0] > 0.55) & (rgb[:, 1] < 0.15) & (rgb[:, 2] < 0.2))  # left (red) columns drawn
    numbers = json.loads((tmp_path / "report" / "report.json").read_text())
    assert numbers["coverage_final"] == json.loads((out / "summary.json").read_text())["coverage_final"]
    assert "lesion coverage at the end" in (tmp_path / "report" / "report.html").read_text()
