"""The shared-memory snapshot ring: exact round trips, overwrite detection, the e-stop flag, in
both its modes (lock-free seqlock, and the lock used on CPUs the seqlock is not proven on); a
locked writer never waits; a writer and a reader in two processes never hand over a torn record."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from tests.service.ring_writer import consistent, run_writer
from workstation.core.state import Snapshot
from workstation.service.control_service import ControlService
from workstation.service.snapshot_ring import (
    ENV_RING_LOCK,
    ESTOP_PRESSED,
    ESTOP_SHUTDOWN,
    SnapshotRing,
    _decode,
    buffer_bytes,
    needs_lock,
    shared_memory,
    snapshots_equal,
)

MODES = ["lock-free", "locked"]


@pytest.fixture(scope="module")
def snaps() -> list[Snapshot]:
    svc = ControlService(rate_hz=125.0, deadman_s=None)  # ticks driven by hand: no deadman
    svc.take_control("a")
    svc.enable("a")
    first = svc.snapshot()
    svc.set_target("a", np.asarray(first.model_tip_m) + [0.0, 0.002, 0.0])
    return [first] + [svc.tick() for _ in range(20)]


@pytest.fixture(params=MODES)
def mode(request: pytest.FixtureRequest) -> str:
    return str(request.param)


def _ring(mode: str, n: int = 8) -> SnapshotRing:
    r = SnapshotRing(bytearray(buffer_bytes(n)), n, lock=threading.Lock() if mode == "locked" else None)
    r.reset()
    assert r.locked == (mode == "locked")
    return r


def test_records_round_trip_exactly(snaps: list[Snapshot], mode: str) -> None:
    r = _ring(mode, 32)
    for s in snaps:
        r.write(s)
    got = r.since(-1)
    assert len(got) == len(snaps)
    assert all(snapshots_equal(a, b) for a, b in zip(got, snaps, strict=True))
    assert r.latest() is not None and snapshots_equal(r.latest(), snaps[-1])  # type: ignore[arg-type]
    assert got[-1].holder == "a" and isinstance(got[0].enabled, bool) and got[0].q.shape == (7,)


def test_strings_none_and_long_messages(snaps: list[Snapshot], mode: str) -> None:
    r = _ring(mode)
    s = replace(snaps[0], seq=0, holder=None, message="é" * 1000, fault="link lost")
    r.write(s)
    back = r.since(-1)[0]
    assert back.holder is None and back.fault == "link lost"
    assert back.message.endswith("…") and len(back.message.encode()) <= 400 and back.message.startswith("éé")


def test_a_reader_that_falls_behind_sees_a_gap(snaps: list[Snapshot], mode: str) -> None:
    r = _ring(mode, 8)
    for s in snaps:  # 21 records into 8 slots
        r.write(s)
    got = r.since(-1)
    assert [s.seq for s in got] == [s.seq for s in snaps[-7:]]  # the oldest were overwritten
    cols = r.columns_since(-1, ["period_s", "target_m"])
    assert cols["seq"].tolist() == [s.seq for s in got]
    np.testing.assert_array_equal(cols["target_m"], np.array([s.target_m for s in got]))
    np.testing.assert_array_equal(cols["period_s"], [s.period_s for s in got])


def test_a_slot_being_written_is_not_read(snaps: list[Snapshot], mode: str) -> None:
    r = _ring(mode, 8)
    for s in snaps[:5]:
        r.write(s)
    r._seqs[4 % 8] = -1  # the writer's "in progress" mark
    assert [s.seq for s in r.since(-1)] == [0, 1, 2, 3]
    assert r.columns_since(-1, ["t_s"])["seq"].tolist() == [0, 1, 2, 3]


def test_the_estop_flag_is_taken_once(mode: str) -> None:
    r = _ring(mode)
    assert not r.take_estop_request()
    r.request_estop()
    assert r.take_estop_request() == ESTOP_PRESSED and not r.take_estop_request()
    r.request_estop(shutdown=True)
    r.request_estop()  # a press wins over a shutdown's
    assert r.take_estop_request() == ESTOP_PRESSED
    r.request_estop(shutdown=True)
    assert r.take_estop_request() == ESTOP_SHUTDOWN and not r.take_estop_request()


def test_a_too_small_buffer_is_refused() -> None:
    with pytest.raises(ValueError, match="too small"):
        SnapshotRing(bytearray(100), 8)


def test_a_locked_writer_never_waits_and_publishes_in_order(snaps: list[Snapshot]) -> None:
    lock = threading.Lock()
    r = SnapshotRing(bytearray(buffer_bytes(32)), 32, lock=lock)
    r.reset()
    r.write(snaps[0])
    with lock:  # a reader holds the lock (e.g. preempted mid-copy)
        t0 = time.perf_counter()
        r.write(snaps[1])
        r.write(snaps[2])
        assert time.perf_counter() - t0 < 0.05 and r.count == 1  # kept, not waited for
    r.write(snaps[3])
    assert [s.seq for s in r.since(-1)] == [s.seq for s in snaps[:4]]


def test_the_mode_follows_the_cpu_and_can_be_forced(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_RING_LOCK, raising=False)
    assert needs_lock("x86_64") is False
    for weak in ("aarch64", "arm64", "armv7l", "ppc64le", "riscv64", "i686"):
        assert needs_lock(weak) is True, weak
    ctx = mp.get_context("spawn")
    assert shared_memory(ctx, 8, locked=True).lock is not None
    assert shared_memory(ctx, 8, locked=False).lock is None
    monkeypatch.setenv(ENV_RING_LOCK, "1")
    assert needs_lock("x86_64") is True and shared_memory(ctx, 8).lock is not None
    monkeypatch.setenv(ENV_RING_LOCK, "0")
    assert needs_lock("aarch64") is False and shared_memory(ctx, 8).lock is None


@pytest.fixture(scope="module")
def base() -> Snapshot:
    return ControlService(rate_hz=125.0).snapshot()


@pytest.fixture(params=MODES)
def writer(request: pytest.FixtureRequest, base: Snapshot) -> Iterator[SnapshotRing]:
    """A ring of 8 slots written flat out by another process (``ring_writer.run_writer``)."""
    ctx = mp.get_context("spawn")
    mem = shared_memory(ctx, 8, locked=request.param == "locked")
    ring = SnapshotRing(mem, 8)
    ring.reset()
    go, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=run_writer, args=(mem, 8, base, go, stop), daemon=True)
    proc.start()
    go.set()
    try:
        t_end = time.monotonic() + 30
        while ring.count < 1000:
            assert proc.is_alive() and time.monotonic() < t_end, "the writer process does not write"
            time.sleep(0.01)
        yield ring
    finally:
        stop.set()
        proc.join(10)
        if proc.is_alive():
            proc.kill()


def test_a_reader_in_another_process_never_gets_a_torn_record(writer: SnapshotRing) -> None:
    ring = writer
    good = torn = cols_rows = 0
    last = ring.count - 1
    c0 = ring.count
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        for s in ring.since(ring.count - 3):  # the slots the writer comes to next
            torn += not consistent(s)
        for s in ring.since(last):
            good += 1
            torn += not consistent(s)
            last = s.seq
        latest = ring.latest()
        torn += latest is not None and not consistent(latest)
        cols = ring.columns_since(ring.count - 8, ["t_s", "period_s", "q"])
        ks = cols["seq"].astype(float)
        assert np.array_equal(cols["t_s"], ks * 1e-3) and np.array_equal(cols["period_s"], ks)
        assert np.array_equal(cols["q"], np.repeat(ks[:, None], 7, axis=1))
        cols_rows += len(ks)
    written = ring.count - c0
    assert torn == 0, f"{torn} torn records handed out ({'locked' if ring.locked else 'lock-free'})"
    assert good > 500 and cols_rows > 500 and written > 5_000, (good, cols_rows, written)


def test_the_stress_does_tear_a_reader_that_skips_the_checks(writer: SnapshotRing) -> None:
    """The control: copying a slot without the seq checks (or the lock) gets torn records under
    the same writer, so the test above would see them if the ring let them through."""
    if writer.locked:
        pytest.skip("the control runs against the lock-free writer")
    ring = writer
    torn = reads = 0
    t_end = time.monotonic() + 5.0  # a loaded machine runs the two processes together less often
    while time.monotonic() < t_end and torn < 5:
        k = ring.count - reads % 2  # the slot being written, or the one just written
        s = _decode(ring._records[k % ring.n].copy())
        reads += 1
        torn += not consistent(s)
    assert torn > 0, f"no torn copy in {reads} unchecked reads: the stress does not race"


def test_the_control_process_runs_with_the_lock_forced(monkeypatch: pytest.MonkeyPatch) -> None:
    from workstation.core.anatomy import DEFAULT_ANATOMY
    from workstation.service.docking import docked_q
    from workstation.service.loop_process import ControlProcess

    monkeypatch.setenv(ENV_RING_LOCK, "1")
    p = ControlProcess(rate_hz=250.0, q0=docked_q(DEFAULT_ANATOMY.lesion_hole).tolist(), fifo_priority=None)
    assert p._ring.locked
    p.start()
    try:
        seq = p.snapshot().seq
        time.sleep(0.4)
        got: list[Any] = p.snapshots_since(seq)
        seqs = [s.seq for s in got]
        assert len(seqs) > 50 and seqs == list(range(seq + 1, seq + 1 + len(seqs)))
        p.estop("test")
        t_end = time.monotonic() + 5
        while not p.snapshot().estop:
            assert time.monotonic() < t_end, "the e-stop did not latch"
            time.sleep(0.01)
    finally:
        p.stop()
