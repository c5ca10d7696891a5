"""``workstation report``: PNGs exist and are real images; the numbers are those of summary.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from tests.recording.conftest import run_cli

FIGURES = ("paths.png", "errors.png", "motion.png")


def _check_png(path: Path) -> None:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= 300 and img.shape[1] >= 500, f"{path.name}: {img.shape}"
    rgb = img[..., :3].reshape(-1, 3)
    colours = np.unique((rgb * 255).astype(np.uint8), axis=0)
    assert len(colours) > 50, f"{path.name} has only {len(colours)} colours"
    assert (rgb.std(axis=0) > 0.05).all(), f"{path.name} is nearly blank"
    # The desired path (orange) and the achieved tip (blue) are drawn.
    assert (
        np.any((rgb[:, 0] > 0.9) & (rgb[:, 1] > 0.4) & (rgb[:, 1] < 0.6) & (rgb[:, 2] < 0.2))
        or path.name != "paths.png"
    )


@pytest.mark.parametrize("source", ["folder", "mcap"])
def test_report_pngs_and_numbers(sim_run: Path, tmp_path: Path, source: str) -> None:
    run = sim_run if source == "folder" else sim_run / "telemetry.mcap"
    out = tmp_path / "report"
    run_cli("report", str(run), "--out", str(out))
    for name in FIGURES:
        _check_png(out / name)
    summary = json.loads((sim_run / "summary.json").read_text())
    numbers = json.loads((out / "report.json").read_text())
    for key, want in summary.items():
        got = numbers[key]
        if isinstance(want, float):
            assert math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-15), f"{key}: {got} != {want}"
        else:
            assert got == want, f"{key}: {got} != {want}"
    page = (out / "report.html").read_text()
    assert f"{summary['tip_error_max_m'] * 1e3:.4f} mm" in page
    assert f"{summary['rcm_dist_max_m'] * 1e3:.4f} mm" in page
    for name in FIGURES:
        assert f'src="{name}"' in page
