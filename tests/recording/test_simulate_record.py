"""``simulate --record`` and ``export``: the MCAP gives back frames.csv byte for byte; the HTML embeds the scene."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

from tests.recording.conftest import run_cli
from workstation.recording.reader import read_recording


def test_record_writes_mcap_and_viser_next_to_frames(sim_run: Path) -> None:
    for name in ("frames.csv", "summary.json", "telemetry.mcap", "scene.viser"):
        assert (sim_run / name).is_file(), f"{name} missing"
    summary = json.loads((sim_run / "summary.json").read_text())
    rec = read_recording(sim_run / "telemetry.mcap")
    assert not rec.truncated and rec.gaps == []
    assert len(rec.states) == summary["frames"]
    assert rec.metadata["sdm.recording"]["scenario"] == summary["scenario"]
    assert len(rec.paths) == 1 and len(rec.paths[0]["poses"]) > 10
    tip_err = [s["tip_error_m"] for s in rec.states]
    assert max(tip_err) >= summary["tip_error_max_m"]  # the max over track frames is one of them


def test_export_csv_is_frames_csv(sim_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "exported.csv"
    run_cli("export", str(sim_run / "telemetry.mcap"), "--csv", str(out))
    assert out.read_bytes() == (sim_run / "frames.csv").read_bytes()


def test_export_html_embeds_the_recording(sim_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay.html"
    run_cli("export", str(sim_run), "--html", str(out))
    text = out.read_text()
    m = re.search(r'window\.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', text)
    assert m is not None, "no embedded recording"
    assert base64.b64decode(m.group(1)) == (sim_run / "scene.viser").read_bytes()
    assert "http://" not in text.replace("http://www.w3.org", "")  # nothing to fetch: plays from disk
