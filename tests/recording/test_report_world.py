"""The report of a world run: its wall contacts and, with ``simulate --compare-feedback``, the tip
error with and without the sensor's feedback (``feedback.png``)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from workstation.app.cli import main
from workstation.recording.report import write_report

SEED = Path(__file__).resolve().parents[2] / "assets" / "scenarios" / "seed_lesion.json"


def test_the_report_draws_the_error_with_and_without_feedback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = copy.deepcopy(json.loads(SEED.read_text()))
    d["world"] = "realistic"
    sc = tmp_path / "sc.json"
    sc.write_text(json.dumps(d))
    run = tmp_path / "run"
    assert main(["simulate", str(sc), "--out", str(run), "--compare-feedback"]) == 0
    printed = capsys.readouterr().out
    assert "without the sensor's feedback" in printed and "wall contact frames" in printed
    assert (run / "without_feedback" / "frames.csv").is_file()
    rep = write_report(run, tmp_path / "report")
    assert [f.name for f in rep.figures] == ["paths.png", "errors.png", "motion.png", "feedback.png", "coverage.png"]
    assert (tmp_path / "report" / "feedback.png").stat().st_size > 10_000
    body = json.loads(rep.json.read_text())
    assert body["wall_contact_frames"] == 0 and body["world"]["name"] == "realistic"
    assert body["without_feedback"]["tip_error_mean_m"] > 5 * body["tip_error_mean_m"]
    html = rep.html.read_text()
    assert "without feedback" in html and "wall contact frames" in html and "feedback.png" in html


def test_a_run_without_a_world_reports_as_before(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert main(["simulate", str(SEED), "--out", str(run)]) == 0
    rep = write_report(run, tmp_path / "report")
    assert [f.name for f in rep.figures] == ["paths.png", "errors.png", "motion.png", "coverage.png"]
    assert "world" not in json.loads(rep.json.read_text())
