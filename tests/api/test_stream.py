"""WebSocket ``/api/v1/stream``: auth, the default rate (≥ 30 Hz), ``?hz=`` lowering it."""

from __future__ import annotations

import json
import time

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.api.conftest import TOKEN, Live


def _ws_url(api: Live, query: str) -> str:
    return api.url.replace("http://", "ws://") + "/api/v1/stream" + query


def _rate(api: Live, query: str, seconds: float = 1.0, **kw: object) -> tuple[float, list[dict[str, object]]]:
    frames = []
    with connect(_ws_url(api, query), open_timeout=5, **kw) as ws:  # type: ignore[arg-type]
        ws.recv(timeout=5)  # the first frame comes at once
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            frames.append(json.loads(ws.recv(timeout=5)))
        dt = time.monotonic() - t0
    return len(frames) / dt, frames


def test_stream_pushes_the_state_at_least_30_hz(api: Live) -> None:
    hz, frames = _rate(api, f"?token={TOKEN}")
    assert hz >= 30.0, f"{hz:.1f} Hz"
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) > 0.9 * len(seqs)  # fresh snapshots
    assert {"tip_m", "rcm_distance_m", "mode", "holder"} <= frames[0].keys()


def test_stream_hz_lowers_the_rate_and_header_auth(api: Live) -> None:
    hz, _ = _rate(api, "?hz=10", additional_headers={"Authorization": f"Bearer {TOKEN}"})
    assert 8.0 <= hz <= 11.5, f"{hz:.1f} Hz"


@pytest.mark.parametrize(("query", "code"), [("", 4401), ("?token=wrong", 4401), (f"?token={TOKEN}&hz=0", 4422)])
def test_stream_refuses_bad_token_or_rate(api: Live, query: str, code: int) -> None:
    with connect(_ws_url(api, query), open_timeout=5) as ws, pytest.raises(ConnectionClosed) as info:
        ws.recv(timeout=5)
    assert info.value.rcvd is not None and info.value.rcvd.code == code
