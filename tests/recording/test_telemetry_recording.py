"""Telemetry recordings read back equal what the loop published: frame count, every value, events."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tests.support.wait import wait_until
from workstation.core.state_schema import StateOut, state_out
from workstation.recording import channels as ch
from workstation.recording.reader import read_recording
from workstation.recording.telemetry import TelemetryRecorder
from workstation.service.control_service import ControlService


@pytest.fixture(scope="module")
def service() -> Iterator[ControlService]:
    # Not started: the test ticks the loop itself, so every published snapshot is known.
    yield ControlService(rate_hz=500.0, deadman_s=None)  # ticks driven by hand: no deadman


def test_read_back_equals_published(service: ControlService, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = TelemetryRecorder(service, path, poll_s=0.005, flush_s=0.2)
    rec.start()
    first = service.snapshot().seq
    svc = service
    for k in range(900):
        if k == 20:
            svc.take_control("t")
        if k == 50:
            svc.enable("t")
        if k == 60:
            svc.set_target("t", np.asarray(svc.snapshot().tip_m) + [0.0, 0.0, -0.002])
        if k == 400:
            svc.estop("t")
        if k == 450:
            svc.reset_estop("t")
        svc.tick()
        if k % 100 == 99:  # let the recorder poll (the history keeps 4096 periods, so nothing is lost)
            time.sleep(0.01)
    last = svc.snapshot().seq
    wait_until(lambda: rec.writer is not None and rec.writer.stats.last_seq == last, 5.0, "the recorder to catch up")
    stats = rec.stop()
    svc.release_control("t")
    published = [s for s in svc.snapshots_since(first - 1) if s.seq <= last]
    # From the snapshot published when recording started (seq 0, made before the first period, is
    # not in the history: then from seq 1) to the last one, every period.
    assert published[0].seq in (first, first + 1) and published[-1].seq == last
    assert [s.seq for s in published] == list(range(published[0].seq, last + 1))

    back = read_recording(path)
    assert not back.truncated and back.gaps == [] and stats.gaps == []
    assert len(back.states) == len(published) == stats.frames
    for got, want in zip(back.states, published, strict=True):
        assert got == state_out(want).model_dump()  # every field, exactly (floats round-trip)
        StateOut.model_validate(got)
    snaps = back.snapshots()
    assert all(
        np.array_equal(a.q, b.q) and a.tip_error_m == b.tip_error_m for a, b in zip(snaps, published, strict=True)
    )
    kinds = [e["kind"] for e in back.events]
    for kind in ("start", "enable", "estop", "estop_reset", "mode", "holder"):
        assert kind in kinds, f"no {kind} event in {kinds}"
    est = next(e for e in back.events if e["kind"] == "estop")
    assert est["level"] == ch.LOG_ERROR and published[[s.seq for s in published].index(est["seq"])].estop
    # Visual channels at most 50 Hz of loop time (900 periods at 500 Hz = 1.8 s): never two within
    # 0.999 / 50 s; fewer when periods come late (a loaded machine: 32 for 40 once), never half.
    dur = published[-1].t_s - published[0].t_s
    assert dur * 50 * 0.5 <= back.messages[ch.TF] <= dur * 50 / 0.999 + 1, (back.messages[ch.TF], dur)


def test_foxglove_schemas_and_summary(service: ControlService, tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = TelemetryRecorder(service, path, poll_s=0.005)
    rec.start()
    for _ in range(50):
        service.tick()
    wait_until(lambda: rec.writer is not None and rec.writer.stats.frames >= 50, 5.0, "50 frames")
    rec.stop()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names == ch.TOPICS
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        tf = next(m for _, c, m in reader.iter_messages(topics=[ch.TF]))
    msg = json.loads(tf.data)
    frames = {(t["parent_frame_id"], t["child_frame_id"]) for t in msg["transforms"]}
    assert frames == {("world", "flange"), ("flange", "snakebase"), ("snakebase", "tip"), ("world", "rcm")}
    for t in msg["transforms"]:
        r = t["rotation"]
        assert abs(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2 + r["w"] ** 2 - 1.0) < 1e-9


class _Source:
    """A snapshot source whose history skips periods (a recorder that fell behind)."""

    def __init__(self, base: object, seqs: list[int]) -> None:
        self.snaps = [dataclasses.replace(base, seq=s, t_s=s * 0.002) for s in seqs]  # type: ignore[type-var]
        self.calls = 0

    def snapshot(self) -> object:
        return self.snaps[0]

    def snapshots_since(self, seq: int) -> list[object]:
        self.calls += 1
        return [s for s in self.snaps if s.seq > seq]  # type: ignore[attr-defined]


def test_gaps_are_recorded(service: ControlService, tmp_path: Path) -> None:
    src = _Source(service.snapshot(), [10, 11, 12, 20, 21])
    rec = TelemetryRecorder(src, tmp_path / "gap.mcap", poll_s=0.005)
    rec.start()
    wait_until(lambda: src.calls >= 2, 5.0, "two polls")
    stats = rec.stop()
    assert stats.gaps == [(12, 20)]
    back = read_recording(tmp_path / "gap.mcap")
    assert back.gaps == [(12, 20)] and len(back.states) == 5
    gap = [e for e in back.events if e["kind"] == "gap"]
    assert len(gap) == 1 and gap[0]["seq"] == 20 and "7 period" in gap[0]["message"]
