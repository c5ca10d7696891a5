"""Scene recordings stream to disk: the ``.viser`` equals viser's own serializer's, memory stays
flat while megabytes of scene pass, a spool cut off mid-way (a killed process) still makes a
complete file, and the size cap ends the scene part with a message."""

from __future__ import annotations

import shutil
import threading
import time
import tracemalloc
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard

from tests.support.wait import wait_until
from workstation.recording.scene import SceneRecorder, SceneSpool, assemble_viser, read_viser, scan_spool


@pytest.fixture
def server() -> Iterator[Any]:
    import viser

    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    srv.scene.add_box("/box", dimensions=(0.1, 0.2, 0.3))
    try:
        yield srv
    finally:
        srv.stop()


def _inner(data: bytes) -> bytes:
    size = int.from_bytes(data[:8], "little")
    out = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=size)
    assert len(out) == size
    return out


def test_the_streamed_file_is_what_viser_serializes(server: Any, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    shared = rng.random((200, 3)).astype(np.float32)
    server.scene.add_point_cloud("/shared", points=shared, colors=(255, 0, 0))
    ser = server.get_scene_serializer()
    spool = SceneSpool(server, tmp_path / "s.spool")
    spool.open()
    frame = server.scene.add_frame("/f")
    for k in range(60):
        frame.position = (k * 0.001, 0.0, 0.0)
        if k % 10 == 0:  # the same buffer again (stored once) and a new one
            server.scene.add_point_cloud("/shared", points=shared, colors=(255, 0, 0))
            server.scene.add_point_cloud(f"/pc{k}", points=rng.random((20, 3)).astype(np.float32), colors=(0, 9, 0))
        ser.insert_sleep(1 / 30)
        spool.insert_sleep(1 / 30)
    server.gui.add_button("not part of the scene")
    spool.close()
    assert spool.error == ""
    ours = tmp_path / "s.viser"
    assemble_viser(spool.path, ours, spool.stats)
    assert _inner(ours.read_bytes()) == _inner(ser.serialize())  # byte for byte, decompressed
    meta = read_viser(ours)
    assert len(meta["messages"]) == spool.stats.messages > 60 and meta["durationSeconds"] == pytest.approx(2.0)
    assert scan_spool(spool.path) == spool.stats  # what the file holds is what was counted


def test_memory_stays_flat_while_the_scene_goes_to_disk(server: Any, tmp_path: Path) -> None:
    rec = SceneRecorder(server, tmp_path / "scene.viser", clock_hz=100.0, flush_s=0.1)
    rec.start()
    rng = np.random.default_rng(1)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for k in range(40):  # 40 × 0.6 MB of distinct point clouds: 24 MB through the recorder
            server.scene.add_point_cloud("/cloud", points=rng.random((50_000, 3)).astype(np.float32), colors=(1, 2, 3))
            if k == 20:
                half = rec.spool_bytes
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert grown < 4e6, f"the recorder kept {grown / 1e6:.1f} MB in memory"
    assert half > 3e6, f"only {half / 1e6:.1f} MB on disk after 12 MB of scene"
    wait_until(lambda: rec.spool_bytes > half + 3e6, 5.0, "the spool to grow on disk", state=lambda: rec.spool_bytes)
    size = rec.stop()
    meta = read_viser(tmp_path / "scene.viser")
    assert size > 8e6 and len(meta["binaryBufferLengths"]) >= 41  # 40 clouds + their colour, once
    assert not rec.spool_path.exists()


def test_a_spool_cut_off_mid_way_still_makes_a_complete_file(server: Any, tmp_path: Path) -> None:
    spool = SceneSpool(server, tmp_path / "live.spool", flush_s=0.0)
    spool.open()
    frame = server.scene.add_frame("/f")
    for k in range(30):
        frame.position = (k * 0.001, 0.0, 0.0)
        spool.insert_sleep(0.05)  # flushes every tick (flush_s = 0)
    flushed = tmp_path / "killed.spool"
    shutil.copy(spool.path, flushed)  # what a kill -9 leaves: the flushed bytes, no end of frame
    data = flushed.read_bytes()
    (tmp_path / "cut.spool").write_bytes(data[: len(data) - 7])  # and a record cut in half
    spool.close()
    for name in ("killed.spool", "cut.spool"):
        stats = scan_spool(tmp_path / name)
        assert stats.messages > 20 and stats.duration_s > 1.0
        out = tmp_path / (name + ".viser")
        assemble_viser(tmp_path / name, out)
        meta = read_viser(out)
        assert len(meta["messages"]) == stats.messages and meta["durationSeconds"] == stats.duration_s


def test_the_size_cap_ends_the_scene_part_with_a_message(server: Any, tmp_path: Path) -> None:
    rec = SceneRecorder(server, tmp_path / "scene.viser", clock_hz=100.0, max_bytes=2_000_000, flush_s=0.05)
    rec.start()
    rng = np.random.default_rng(2)
    stop = threading.Event()

    def churn() -> None:
        while not stop.is_set():
            server.scene.add_point_cloud("/c", points=rng.random((20_000, 3)).astype(np.float32), colors=(1, 2, 3))
            time.sleep(0.01)

    t = threading.Thread(target=churn, daemon=True)
    t.start()
    try:
        wait_until(lambda: rec.ended, 20.0, "the cap", state=lambda: rec.spool_bytes)
    finally:
        stop.set()
        t.join(5)
    assert "cap of 2 MB" in rec.ended and "the telemetry goes on" in rec.ended
    at_cap = rec.spool_bytes
    time.sleep(0.3)
    assert rec.spool_bytes == at_cap  # nothing more is written
    rec.stop()
    assert len(read_viser(tmp_path / "scene.viser")["messages"]) > 5


def test_a_scene_that_could_not_be_written_is_kept_and_made_at_the_next_start(server: Any, tmp_path: Path) -> None:
    from typing import cast

    from workstation.recording.manager import RecordingManager
    from workstation.recording.telemetry import SnapshotSource
    from workstation.service.control_service import ControlService

    svc = ControlService(rate_hz=500.0)
    svc.start()
    try:
        m = RecordingManager(svc, tmp_path, scene_server=server, min_free_bytes=0)
        rid = m.start("test").id
        frame = server.scene.add_frame("/f")
        for k in range(20):
            frame.position = (k * 0.001, 0.0, 0.0)
            time.sleep(0.03)
        (tmp_path / rid / "scene.viser").mkdir()  # in the way: the rename of scene.viser.part fails
        info = m.stop(rid)
    finally:
        svc.stop()
    assert info.state == "done" and "scene: cannot write scene.viser" in info.error and "kept in" in info.error
    assert (tmp_path / rid / "scene.viser.spool").exists() and "scene.viser" not in info.files
    (tmp_path / rid / "scene.viser").rmdir()

    later = RecordingManager(cast(SnapshotSource, None), tmp_path, recover=False)
    assert later.recover() == [rid]
    after = later.get(rid)
    assert after is not None and after.state == "done" and after.error == "", after
    assert "scene.viser" in after.files and after.viser_bytes > 0
    assert len(read_viser(tmp_path / rid / "scene.viser")["messages"]) >= 20
    assert not (tmp_path / rid / "scene.viser.spool").exists()
