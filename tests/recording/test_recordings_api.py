"""REST recordings: start, 409 while one runs, stop, list, downloads (header or ?token=), 404/422/401."""

from __future__ import annotations

import time
import urllib.error
import urllib.request
from collections.abc import Iterator

import pytest

from tests.api.conftest import TOKEN, Live, serve_live


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    yield from serve_live()


def _get_raw(url: str, token_header: str | None = None) -> tuple[int, bytes]:
    headers = {"Authorization": f"Bearer {token_header}"} if token_header else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_recording_lifecycle(live: Live) -> None:
    r = live.call("POST", "/recordings")
    assert r.status == 201, r.body
    rid = r.body["id"]
    assert r.body["state"] == "recording" and r.body["scene"] is False  # create_app's own manager: telemetry only
    busy = live.call("POST", "/recordings")
    assert busy.status == 409 and rid in busy.body["detail"]

    t_end = time.monotonic() + 10.0
    while live.call("GET", f"/recordings/{rid}").body["frames"] < 100:  # 125 Hz: ~1 s
        assert time.monotonic() < t_end, "the recording does not grow"
        time.sleep(0.05)
    early = live.call("GET", f"/recordings/{rid}/files/telemetry.mcap")
    assert early.status == 409, "a running recording is not downloadable"

    stopped = live.call("POST", f"/recordings/{rid}/stop")
    assert stopped.status == 200 and stopped.body["state"] == "done", stopped.body
    assert stopped.body["frames"] >= 100 and stopped.body["mcap_bytes"] > 1000 and stopped.body["gaps"] == 0
    assert set(stopped.body["files"]) == {"telemetry.mcap", "frames.csv"}
    again = live.call("POST", f"/recordings/{rid}/stop")
    assert again.status == 200 and again.body["frames"] == stopped.body["frames"]

    listed = live.call("GET", "/recordings")
    assert listed.status == 200 and rid in [x["id"] for x in listed.body]

    st, mcap = _get_raw(live.url + stopped.body["downloads"]["telemetry.mcap"], TOKEN)
    assert st == 200 and mcap[:8] == b"\x89MCAP0\r\n" and len(mcap) == stopped.body["mcap_bytes"]
    st, csv = _get_raw(live.url + stopped.body["downloads"]["frames.csv"] + f"?token={TOKEN}")
    assert st == 200
    rows = csv.decode().splitlines()
    assert rows[0].startswith("t_s,q1,") and len(rows) == stopped.body["frames"] + 1

    assert _get_raw(live.url + stopped.body["downloads"]["frames.csv"])[0] == 401
    assert _get_raw(live.url + stopped.body["downloads"]["frames.csv"] + "?token=wrong")[0] == 401
    assert live.call("GET", f"/recordings/{rid}/files/replay.html").status == 404  # no scene here
    assert live.call("GET", f"/recordings/{rid}/files/other.txt").status == 422


def test_unknown_and_malformed_ids(live: Live) -> None:
    assert live.call("POST", "/recordings/20000101-000000/stop").status == 404
    assert live.call("GET", "/recordings/20000101-000000").status == 404
    bad = live.call("GET", "/recordings/..%2Fetc")
    assert bad.status in (404, 422)
    r = live.call("POST", "/recordings/not-an-id/stop")
    assert r.status == 422 and r.body["field"] == "path.rec_id"
    assert live.call("GET", "/recordings", token="wrong").status == 401


def test_a_corrupt_recording_is_a_409_not_a_500(live: Live) -> None:
    root = live.server.server.config.app.state.recordings.root
    folder = root / "20000102-030405"
    folder.mkdir()
    (folder / "telemetry.mcap").write_bytes(b"not an mcap file at all")
    listed = live.call("GET", "/recordings/20000102-030405")
    assert listed.status == 200 and listed.body["state"] == "failed"  # never stopped: readable up to its last flush
    r = live.call("GET", "/recordings/20000102-030405/files/frames.csv")
    assert r.status == 409 and "cannot make frames.csv" in r.body["detail"], r.body
