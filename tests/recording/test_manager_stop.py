"""``RecordingManager.stop`` while its files are being written: readers see "recording", never a
dead run's "failed", and a second stop gets the finished result."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from workstation.recording.manager import RecordingInfo, RecordingManager
from workstation.service.control_service import ControlService


class _SlowScene:
    """Stands in for the scene recorder: its ``stop()`` (writing ``scene.viser``) takes a while."""

    ended = ""
    spool_bytes = 0

    def __init__(self, path: Path, release: threading.Event) -> None:
        self.path, self.release = path, release

    def start(self) -> None:
        pass

    def stop(self) -> int:
        self.release.wait(10.0)
        self.path.write_bytes(b"x" * 10)
        return 10


def test_a_recording_being_stopped_reads_as_recording_then_done(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import workstation.recording.manager as manager

    release = threading.Event()
    monkeypatch.setattr(manager, "SceneRecorder", lambda server, path, **kw: _SlowScene(Path(path), release))
    svc = ControlService(rate_hz=500.0)
    svc.tick()
    m = RecordingManager(svc, tmp_path, scene_server=object())
    rid = m.start("test").id
    svc.tick()
    results: dict[str, RecordingInfo] = {}
    first = threading.Thread(target=lambda: results.setdefault("first", m.stop(rid)))
    first.start()
    deadline = time.monotonic() + 5.0
    while m.active is not None and time.monotonic() < deadline:
        time.sleep(0.005)
    assert m.active is None  # detached: a new recording could start
    during = m.get(rid)
    assert during is not None and during.state == "recording" and during.error == "", during
    assert [i.state for i in m.list() if i.id == rid] == ["recording"]
    second = threading.Thread(target=lambda: results.setdefault("second", m.stop(rid)))
    second.start()
    time.sleep(0.1)
    assert second.is_alive()  # waits for the first stop's result
    release.set()
    first.join(10.0)
    second.join(10.0)
    after = m.get(rid)
    assert after is not None and after.state == "done" and "scene.viser" in after.files
    assert results["second"].state == "done" and results["first"].state == "done"
