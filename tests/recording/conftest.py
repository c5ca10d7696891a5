"""Recording fixtures: one ``simulate --record`` run of a short scenario (a subprocess of this checkout)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHORT_SCENARIO = Path(__file__).resolve().parent / "data" / "short_lesion.json"


def run_cli(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    """``python -m workstation ARGS`` in this checkout; fails the test on a non-zero exit."""
    proc = subprocess.run(
        [sys.executable, "-m", "workstation", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
    )
    assert proc.returncode == 0, f"workstation {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with frames.csv, summary.json, telemetry.mcap and scene.viser of the short scenario."""
    out = tmp_path_factory.mktemp("sim")
    run_cli("simulate", str(SHORT_SCENARIO), "--out", str(out), "--record")
    return out
