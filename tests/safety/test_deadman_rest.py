"""The deadman over REST, on a real socket: while motion is enabled the holder must send a command or
``POST /control/heartbeat`` at least every 0.5 s, otherwise the loop disables motion (within 1 s),
a running path stops; reads (GET /state, the stream) never count; the lease outlives the deadman."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from tests.api.conftest import Live, serve_live
from tests.support.wait import wait_until
from workstation.core.state import Snapshot
from workstation.service.lease import DEADMAN_S

A = "alice"


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    yield from serve_live()


@pytest.fixture
def api(live: Live) -> Iterator[Live]:
    live.reset()
    yield live
    live.reset()


def _take_and_enable(api: Live) -> None:
    assert api.call("POST", "/control", client=A).status == 200
    assert api.call("POST", "/enable", client=A).status == 200


def _side(api: Live, d_m: float) -> list[float]:
    s = api.service.snapshot()
    side = np.cross(s.entry_axis, [0.0, 1.0, 0.0])
    return (np.asarray(s.model_tip_m) + d_m * side / np.linalg.norm(side)).tolist()


def _trip(api: Live, since_seq: int) -> Snapshot:
    """The first snapshot after ``since_seq`` with motion disabled (waits up to 3 s)."""
    svc = api.service
    wait_until(lambda: not svc.snapshot().enabled, 3.0, "motion disabled by the deadman")
    return next(s for s in svc.snapshots_since(since_seq) if not s.enabled)


def test_a_silent_rest_holder_loses_motion_within_a_second_and_keeps_the_lease(api: Live) -> None:
    _take_and_enable(api)
    r = api.call("PUT", "/target", {"position_m": _side(api, 0.002)}, client=A)
    assert r.status == 200
    seq = api.service.snapshot().seq
    trip = _trip(api, seq)
    silent = trip.heartbeat_age_s
    assert DEADMAN_S < silent <= DEADMAN_S + 0.1, f"disabled {silent:.3f} s after the last command"
    assert silent <= 1.0  # the bound for REST holders
    assert trip.stop_reason.startswith("deadman:") and trip.holder is not None
    assert api.service.holder == trip.holder  # the lease lasts longer than the deadman
    body = api.call("GET", "/state", client=A).body
    assert not body["enabled"] and body["stop_reason"].startswith("deadman:")
    print(f"\nREST holder silent → motion disabled after {silent * 1e3:.0f} ms of silence (loop time)")


def test_reads_are_nobodys_heartbeat(api: Live) -> None:
    _take_and_enable(api)
    stop = threading.Event()

    def poll() -> None:  # the holder itself and another client read as fast as they like
        while not stop.is_set():
            api.call("GET", "/state", client=A)
            api.call("GET", "/state", client="bob")
            api.call("GET", "/paths/1", client=A)
            time.sleep(0.02)

    reader = threading.Thread(target=poll, daemon=True)
    reader.start()
    try:
        seq = api.service.snapshot().seq
        trip = _trip(api, seq)
    finally:
        stop.set()
        reader.join(5.0)
    assert trip.heartbeat_age_s <= DEADMAN_S + 0.1


def test_heartbeats_or_commands_keep_motion_enabled(api: Live) -> None:
    _take_and_enable(api)
    seq = api.service.snapshot().seq
    with api.keep_alive(A, every_s=0.1):
        time.sleep(1.5)
    t_end = time.monotonic() + 1.5
    k = 0
    while time.monotonic() < t_end:  # commands alone, every 0.1 s
        assert api.call("PUT", "/target", {"position_m": _side(api, 0.0005 * (k % 2))}, client=A).status == 200
        k += 1
        time.sleep(0.1)
    seen = api.service.snapshots_since(seq)
    assert len(seen) > 300 and all(s.enabled for s in seen), "motion was disabled while the holder spoke"
    assert max(s.heartbeat_age_s for s in seen) < DEADMAN_S


def test_a_path_stops_when_its_holder_goes_silent(api: Live) -> None:
    _take_and_enable(api)
    pts = [_side(api, 0.001), _side(api, 0.004)]
    r = api.call("POST", "/paths", {"points_m": pts, "speed_m_s": 0.001}, client=A)
    assert r.status == 201
    pid = r.body["id"]
    with api.keep_alive(A):
        wait_until(lambda: api.service.snapshot().mode == "path", 5.0, "the path running")
    seq = api.service.snapshot().seq
    trip = _trip(api, seq)
    assert trip.path_id == 0
    status = api.call("GET", f"/paths/{pid}", client=A).body
    assert status["state"] == "stopped" and status["fraction"] < 1.0
    q = np.asarray(api.service.snapshot().q)
    time.sleep(0.3)
    np.testing.assert_allclose(api.service.snapshot().q, q, atol=1e-12)  # nothing moves after the trip
