"""Recordings on a really full disk (a small tmpfs): a dead telemetry writer shows as ``failed``
with the reason (manager, GUI status, API), the API answers a named 507 and never a 500,
nothing written is lost, and the scene part ends first so the telemetry keeps room."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.api.conftest import TOKEN, Live
from tests.support.disk import fill, free_bytes, small_disk
from tests.support.wait import wait_until
from workstation.api.app import create_app
from workstation.api.server import ApiServer
from workstation.recording.manager import RecordingBusyError, RecordingManager, RecordingStorageError
from workstation.recording.reader import read_recording
from workstation.recording.scene import read_viser
from workstation.scene.panel import record_status
from workstation.service.control_service import ControlService

NO_SPACE = "No space left on device"


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[Path]:
    with small_disk(tmp_path / "disk", 6 << 20) as d:
        yield d


@pytest.fixture
def service() -> Iterator[ControlService]:
    svc = ControlService(rate_hz=500.0)
    svc.start()
    try:
        yield svc
    finally:
        svc.stop()


def _contiguous(seqs: list[int]) -> bool:
    return seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_a_writer_killed_by_a_full_disk_shows_failed_and_keeps_what_it_wrote(
    disk: Path, service: ControlService
) -> None:
    m = RecordingManager(service, disk / "recs", min_free_bytes=1 << 20)
    rid = m.start("test").id
    folder = disk / "recs" / rid
    wait_until(lambda: m.active is not None and m.active.frames > 800, 20, "800 frames (a few flushes)")
    filler = fill(disk)
    failed = wait_until(
        lambda: (a := m.active) is not None and a.state == "failed" and a, 10, "the recording to show failed"
    )
    assert failed.error.startswith("telemetry: ") and NO_SPACE in failed.error, failed.error
    status = record_status(failed)  # the GUI's Recording folder
    assert "FAILED" in status and NO_SPACE in status and "REC" not in status
    with pytest.raises(RecordingBusyError, match=f"{rid} failed .*{NO_SPACE}"):
        m.start("again")
    written = read_recording(folder / "telemetry.mcap.part")  # cut back to its last flush
    assert written.truncated and len(written.states) > 500 and _contiguous([s["seq"] for s in written.states])

    filler2 = fill(disk, "filler2")  # the cut freed a few pages: full again
    with pytest.raises(RecordingStorageError, match=f"{rid}: cannot write recording.json: {NO_SPACE}"):
        m.stop(rid)
    shown = m.get(rid)
    assert shown is not None and shown.state == "failed" and "recording.json not written" in shown.error
    assert [i.state for i in m.list() if i.id == rid] == ["failed"]
    assert m.active is None and not (folder / "recording.json").exists()

    filler.unlink()
    filler2.unlink()
    saved = m.stop(rid)  # again, with room: written
    assert saved.state == "failed" and NO_SPACE in saved.error and "recording.json" not in saved.error
    assert saved.files == ["telemetry.mcap", "frames.csv"] and (folder / "recording.json").exists()
    assert sorted(p.name for p in folder.iterdir()) == ["recording.json", "telemetry.mcap"]
    back = read_recording(folder / "telemetry.mcap")
    assert len(back.states) == len(written.states)
    m.close()


def _live(service: ControlService, mgr: RecordingManager) -> Live:
    server = ApiServer(create_app(service, TOKEN, scene_port=8080, recordings=mgr), "127.0.0.1", 0)
    server.start()
    return Live(service, server)  # type: ignore[arg-type]


def test_the_api_answers_a_full_disk_with_a_named_507(disk: Path, service: ControlService) -> None:
    mgr = RecordingManager(service, disk / "recs", min_free_bytes=512 << 10)
    live = _live(service, mgr)
    statuses: list[int] = []

    def call(method: str, path: str) -> Any:
        r = live.call(method, path)
        statuses.append(r.status)
        return r

    try:
        filler = fill(disk)
        r = call("POST", "/recordings")
        assert r.status == 507 and r.body["error"] == "insufficient_storage", r.body
        assert "MB free on the recordings disk" in r.body["detail"]
        filler.unlink()

        r = call("POST", "/recordings")
        assert r.status == 201, r.body
        rid = r.body["id"]
        wait_until(lambda: call("GET", f"/recordings/{rid}").body["frames"] > 800, 20, "800 frames")
        filler = fill(disk)
        got = wait_until(lambda: (b := call("GET", f"/recordings/{rid}").body)["state"] == "failed" and b, 10, "failed")
        assert NO_SPACE in got["error"], got
        filler2 = fill(disk, "filler2")
        r = call("POST", f"/recordings/{rid}/stop")
        assert r.status == 507 and r.body["error"] == "insufficient_storage" and "recording.json" in r.body["detail"]
        r = call("GET", f"/recordings/{rid}")
        assert r.status == 200 and r.body["state"] == "failed" and "recording.json not written" in r.body["error"]
        assert call("GET", "/recordings").status == 200
        r = call("GET", f"/recordings/{rid}/files/frames.csv")  # derived on first request: no room
        assert r.status == 507 and "frames.csv" in r.body["detail"], r.body

        filler.unlink()
        filler2.unlink()
        r = call("POST", f"/recordings/{rid}/stop")
        assert r.status == 200 and r.body["state"] == "failed" and NO_SPACE in r.body["error"], r.body
        filler = fill(disk)
        r = call("GET", f"/recordings/{rid}/files/frames.csv")
        assert r.status == 507 and "frames.csv" in r.body["detail"], r.body
        filler.unlink()
        r = call("GET", f"/recordings/{rid}/files/frames.csv")
        assert r.status == 200 and r.body.count("\n") > 500
        assert 500 not in statuses
    finally:
        live.server.stop()
        mgr.close()


def test_the_scene_part_ends_first_and_keeps_room_for_the_telemetry(disk: Path, service: ControlService) -> None:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    frame = server.scene.add_frame("/moving")
    stop = threading.Event()

    def move() -> None:
        k = 0
        while not stop.is_set():
            frame.position = (k * 1e-4, 0.0, 0.0)
            k += 1
            time.sleep(1 / 60)

    mover = threading.Thread(target=move, daemon=True)
    mover.start()
    mgr = RecordingManager(service, disk / "recs", scene_server=server, min_free_bytes=2 << 20)
    try:
        rid = mgr.start("test").id
        wait_until(lambda: mgr.active is not None and mgr.active.frames > 200, 20, "200 frames")
        fill_to = free_bytes(disk) - (1 << 20)  # leave 1 MB: below the 2 MB the scene keeps free
        (disk / "filler").write_bytes(b"\0" * fill_to)
        info = wait_until(
            lambda: (a := mgr.active) is not None and "left on the disk" in a.error and a, 10, "the scene to end"
        )
        assert info.state == "recording" and "keeps 2 MB for the telemetry" in info.error, info.error
        frames = info.frames
        wait_until(lambda: mgr.active is not None and mgr.active.frames > frames + 200, 10, "the telemetry going on")
        done = mgr.stop(rid)
        assert done.state == "done" and "left on the disk" in done.error
        assert set(done.files) == {"telemetry.mcap", "frames.csv", "scene.viser", "replay.html"}
        assert read_viser(disk / "recs" / rid / "scene.viser")["durationSeconds"] > 0.2
        assert not read_recording(disk / "recs" / rid / "telemetry.mcap").truncated
    finally:
        stop.set()
        mover.join(5)
        mgr.close()
        server.stop()
