"""A recording of the real ``workstation serve`` across its end: SIGTERM finishes it intact
(``done``, every file complete); SIGKILL leaves only temporary names, never a partial file
listed as finished, and the next start finishes it as ``failed``, readable up to its last flush."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from tests.support.net import free_port
from tests.support.wait import wait_until
from workstation.recording.manager import RecordingManager
from workstation.recording.reader import read_recording
from workstation.recording.scene import read_viser
from workstation.recording.telemetry import SnapshotSource

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "signal-test-token-0123456789abcdef"


class _Serve:
    def __init__(self, recordings: Path) -> None:
        self.api_port = free_port()
        env = dict(os.environ, WORKSTATION_TOKEN=TOKEN, WORKSTATION_RECORDINGS=str(recordings))
        cmd = [sys.executable, "-m", "workstation", "serve", "--port", str(free_port())]
        cmd += ["--api-port", str(self.api_port), "--idle-poll", "off"]
        out = subprocess.PIPE
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        assert self.proc.stdout is not None
        t_end = time.monotonic() + 90
        while time.monotonic() < t_end:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            if line.startswith("REST API:"):
                return
        self.proc.kill()
        raise AssertionError("serve did not get ready:\n" + "".join(self.lines))

    def call(self, method: str, path: str) -> Any:
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.api_port}/api/v1{path}",
            method=method,
            headers={"Authorization": f"Bearer {TOKEN}"},
        )
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def output(self, timeout_s: float) -> str:
        out, _ = self.proc.communicate(timeout=timeout_s)
        return "".join(self.lines) + out


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[_Serve]:
    s = _Serve(tmp_path / "recordings")
    try:
        yield s
    finally:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait(30)


def _record(serve: _Serve, frames: int) -> str:
    rec = serve.call("POST", "/recordings")
    assert rec["state"] == "recording" and rec["scene"] is True, rec
    rid = str(rec["id"])
    wait_until(lambda: serve.call("GET", f"/recordings/{rid}")["frames"] >= frames, 30, f"{frames} frames")
    return rid


def test_sigterm_finishes_a_running_recording_intact(serve: _Serve, tmp_path: Path) -> None:
    rid = _record(serve, 300)
    serve.proc.send_signal(signal.SIGTERM)
    out = serve.output(60)
    assert serve.proc.returncode == 0 and "stopped." in out and "Traceback" not in out, out
    folder = tmp_path / "recordings" / rid
    info = json.loads((folder / "recording.json").read_text())
    assert info["state"] == "done" and info["error"] == "", info
    assert sorted(p.name for p in folder.iterdir()) == ["recording.json", "scene.viser", "telemetry.mcap"]
    tel = read_recording(folder / "telemetry.mcap")
    assert not tel.truncated and len(tel.states) == info["frames"] >= 300
    scene = read_viser(folder / "scene.viser")
    assert len(scene["messages"]) > 10 and scene["durationSeconds"] > 1.0
    assert os.path.getsize(folder / "scene.viser") == info["viser_bytes"]


def test_sigkill_leaves_no_partial_file_listed_and_the_next_start_finishes_it(serve: _Serve, tmp_path: Path) -> None:
    root = tmp_path / "recordings"
    rid = _record(serve, 300)
    folder = root / rid
    assert sorted(p.name for p in folder.iterdir()) == [".lock", "scene.viser.spool", "telemetry.mcap.part"]
    assert serve.call("GET", f"/recordings/{rid}")["files"] == []
    time.sleep(0.6)  # one more flush of both
    serve.proc.send_signal(signal.SIGKILL)
    serve.proc.wait(30)

    later = RecordingManager(cast(SnapshotSource, None), root, recover=False)
    before = later.get(rid)
    assert before is not None and before.state == "failed" and before.files == []  # nothing complete to offer
    assert later.recover() == [rid]
    after = later.get(rid)
    assert after is not None and after.state == "failed" and "ended while recording" in after.error, after
    assert after.files == ["telemetry.mcap", "frames.csv", "scene.viser", "replay.html"]
    assert sorted(p.name for p in folder.iterdir()) == ["recording.json", "scene.viser", "telemetry.mcap"]
    tel = read_recording(folder / "telemetry.mcap")
    seqs = [s["seq"] for s in tel.states]
    assert tel.truncated and len(seqs) >= 300 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert after.frames == len(seqs) and after.duration_s == pytest.approx(len(seqs) / 125.0)
    scene = read_viser(folder / "scene.viser")
    assert len(scene["messages"]) > 10 and scene["durationSeconds"] > 1.0
    assert later.recover() == []  # finished once
