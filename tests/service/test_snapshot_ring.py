"""The shared-memory snapshot ring: exact round trips, overwrite detection, the e-stop flag."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from workstation.core.state import Snapshot
from workstation.service.control_service import ControlService
from workstation.service.snapshot_ring import SnapshotRing, buffer_bytes, snapshots_equal


@pytest.fixture(scope="module")
def snaps() -> list[Snapshot]:
    svc = ControlService(rate_hz=125.0)
    svc.take_control("a")
    svc.enable("a")
    first = svc.snapshot()
    svc.set_target("a", np.asarray(first.model_tip_m) + [0.0, 0.002, 0.0])
    return [first] + [svc.tick() for _ in range(20)]


def _ring(n: int = 8) -> SnapshotRing:
    r = SnapshotRing(bytearray(buffer_bytes(n)), n)
    r.reset()
    return r


def test_records_round_trip_exactly(snaps: list[Snapshot]) -> None:
    r = _ring(32)
    for s in snaps:
        r.write(s)
    got = r.since(-1)
    assert len(got) == len(snaps)
    assert all(snapshots_equal(a, b) for a, b in zip(got, snaps, strict=True))
    assert r.latest() is not None and snapshots_equal(r.latest(), snaps[-1])  # type: ignore[arg-type]
    assert got[-1].holder == "a" and isinstance(got[0].enabled, bool) and got[0].q.shape == (7,)


def test_strings_none_and_long_messages(snaps: list[Snapshot]) -> None:
    r = _ring()
    s = replace(snaps[0], seq=0, holder=None, message="é" * 1000, fault="link lost")
    r.write(s)
    back = r.since(-1)[0]
    assert back.holder is None and back.fault == "link lost"
    assert back.message.endswith("…") and len(back.message.encode()) <= 400 and back.message.startswith("éé")


def test_a_reader_that_falls_behind_sees_a_gap(snaps: list[Snapshot]) -> None:
    r = _ring(8)
    for s in snaps:  # 21 records into 8 slots
        r.write(s)
    got = r.since(-1)
    assert [s.seq for s in got] == [s.seq for s in snaps[-7:]]  # the oldest were overwritten
    cols = r.columns_since(-1, ["period_s", "target_m"])
    assert cols["seq"].tolist() == [s.seq for s in got]
    np.testing.assert_array_equal(cols["target_m"], np.array([s.target_m for s in got]))
    np.testing.assert_array_equal(cols["period_s"], [s.period_s for s in got])


def test_a_slot_being_written_is_not_read(snaps: list[Snapshot]) -> None:
    r = _ring(8)
    for s in snaps[:5]:
        r.write(s)
    r._seqs[4 % 8] = -1  # the writer's "in progress" mark
    assert [s.seq for s in r.since(-1)] == [0, 1, 2, 3]
    assert r.columns_since(-1, ["t_s"])["seq"].tolist() == [0, 1, 2, 3]


def test_the_estop_flag_is_taken_once() -> None:
    r = _ring()
    assert not r.take_estop_request()
    r.request_estop()
    assert r.take_estop_request() and not r.take_estop_request()


def test_a_too_small_buffer_is_refused() -> None:
    with pytest.raises(ValueError, match="too small"):
        SnapshotRing(bytearray(100), 8)
