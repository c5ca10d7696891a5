"""The coverage routes against a live loop: the coverage grows while a path runs into the lesion (in
``GET /state`` and ``GET /coverage``, its voxels along the tip's path), only the holder resets it,
every route needs the token; a recording carries it on ``/coverage`` and its report draws it."""

from __future__ import annotations

import base64
import json
import time
from pathlib import Path

import numpy as np
import pytest
from websockets.sync.client import connect

from tests.api.conftest import TOKEN, Live
from tests.support.browser import holder_kept_alive
from tests.support.wait import wait_until
from workstation.core import unpack_mask
from workstation.recording import read_recording, write_report

ME = "coverage-tests"


def test_coverage_grows_along_a_path_and_only_the_holder_resets_it(api: Live) -> None:
    c0 = api.call("GET", "/coverage")
    assert c0.status == 200, c0.body
    assert c0.body["voxel_m"] == 0.001 and c0.body["radius_m"] == 0.002
    assert c0.body["n_voxels"] > 10_000  # the default lesion, 12.2 cm³ at 1 mm voxels
    snap = api.service.snapshot()
    tip, n = np.asarray(snap.tip_m), -np.asarray(snap.entry_axis)  # the docked tip is beyond the lesion: back
    api.call("POST", "/control", client=ME)
    api.call("POST", "/coverage/reset", client=ME)
    end = tip + 0.014 * n  # from the docked tip (5.5 mm beyond the wall) 8.5 mm into the lesion
    r = api.call("POST", "/paths", {"points_m": [tip.tolist(), end.tolist()], "speed_m_s": 0.01}, client=ME)
    assert r.status == 201, r.body
    seen: list[float] = []
    with api.keep_alive(ME), holder_kept_alive(api.service):  # the REST lease; the deadman's beats unhurried by HTTP
        assert api.call("POST", "/enable", client=ME).status == 200
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            seen.append(api.call("GET", "/state").body["coverage"])
            state = api.call("GET", f"/paths/{r.body['id']}", client=ME).body["state"]
            if state in ("done", "stopped"):
                break
            time.sleep(0.1)
        api.call("POST", "/disable", client=ME)
    stopped_at = api.service.snapshot().seq  # motion disabled: the tip stands still from here
    wait_until(lambda: api.call("GET", "/coverage").body["seq"] > stopped_at + 5, 2.0, "the tracker past the stop")
    assert state == "done", (state, api.service.snapshot().stop_reason)
    assert seen[-1] > seen[0] and np.all(np.diff(seen) >= 0), seen  # grew while the path ran, never shrank
    assert len({round(v, 6) for v in seen}) >= 3, seen  # in steps, while it ran
    body = api.call("GET", "/coverage?points=true").body
    url = api.url.replace("http://", "ws://") + f"/api/v1/stream?token={TOKEN}"
    with connect(url, open_timeout=5) as ws:  # the stream carries it too
        assert json.loads(ws.recv(timeout=5))["coverage"] == body["fraction"]
    assert body["fraction"] == body["n_covered"] / body["n_voxels"] > 0.005
    mask = unpack_mask(base64.b64decode(body["covered_mask"]), tuple(body["shape"]))
    inside = unpack_mask(base64.b64decode(body["inside_mask"]), tuple(body["shape"]))
    assert int(mask.sum()) == body["n_covered"] == len(body["covered_m"]) and not np.any(mask & ~inside)
    # every covered voxel within the radius of the tip's path (the line docked tip → end, ± tracking)
    P = np.asarray(body["covered_m"])
    t = np.clip((P - tip) @ n / 0.014, 0.0, 1.0)
    assert np.max(np.linalg.norm(P - (tip + 0.014 * t[:, None] * n), axis=1)) <= 0.002 + 2e-4
    assert api.service.lesion.signed_distance(P).max() <= 0.0
    # Reset: not without the token, not by a non-holder; the holder's empties it.
    assert api.call("POST", "/coverage/reset", token=None).status == 401
    assert api.call("POST", "/coverage/reset", token="wrong-token-0123456789").status == 401
    r = api.call("POST", "/coverage/reset", client="someone-else")
    assert r.status == 409 and r.body["error"] == "not_holder", r.body
    assert api.call("GET", "/coverage").body["n_covered"] == body["n_covered"]  # untouched
    assert api.call("GET", "/coverage", token=None).status == 401
    r = api.call("POST", "/coverage/reset", client=ME)
    assert r.status == 200 and r.body["n_covered"] == 0 and r.body["fraction"] == 0.0, r.body
    time.sleep(0.3)  # the tip stands still inside the lesion: at most its own sphere again
    after = api.call("GET", "/coverage").body
    assert after["n_covered"] * 1e-9 <= 4 / 3 * np.pi * 0.0022**3 and after["n_covered"] < body["n_covered"] / 2


def test_a_recording_carries_the_coverage_and_its_report_draws_it(api: Live, tmp_path: Path) -> None:
    api.call("POST", "/control", client=ME)
    api.call("POST", "/coverage/reset", client=ME)
    rec = api.call("POST", "/recordings")
    assert rec.status == 201, rec.body
    _into_the_lesion(api, 0.012)
    time.sleep(0.4)  # the tip stands still; the tracker's last sweeps
    stopped = api.call("POST", f"/recordings/{rec.body['id']}/stop")
    assert stopped.status == 200, stopped.body
    final = api.call("GET", "/coverage").body
    mcap = api.server.server.config.app.state.recordings.root / rec.body["id"] / "telemetry.mcap"
    msgs = read_recording(mcap, topics={"/coverage"}).coverage
    fractions = [m["fraction"] for m in msgs]
    assert len(msgs) >= 3 and fractions[-1] > fractions[0] and np.all(np.diff(fractions) >= 0), fractions
    last = msgs[-1]
    assert last["n_covered"] == final["n_covered"] > 0 and last["covered_mask"] == final["covered_mask"]
    assert sum(1 for m in msgs if m["covered_mask"]) <= 2 + (msgs[-1]["t_s"] - msgs[0]["t_s"]) / 1.0  # ≤ 1 mask/s
    report = write_report(mcap, tmp_path / "report")
    assert tmp_path / "report" / "coverage.png" in report.figures
    assert report.summary is not None and report.summary.coverage_final == pytest.approx(last["fraction"])


def _into_the_lesion(api: Live, depth_m: float) -> None:
    """Run a path from the tip ``depth_m`` back along the hole axis (into the lesion from the docked tip)."""
    snap = api.service.snapshot()
    tip, n = np.asarray(snap.tip_m), -np.asarray(snap.entry_axis)
    path = {"points_m": [tip.tolist(), (tip + depth_m * n).tolist()], "speed_m_s": 0.01}
    r = api.call("POST", "/paths", path, client=ME)
    assert r.status == 201, r.body
    with api.keep_alive(ME), holder_kept_alive(api.service):  # the REST lease; the deadman's beats unhurried by HTTP
        assert api.call("POST", "/enable", client=ME).status == 200
        state = wait_until(
            lambda: (
                (st := api.call("GET", f"/paths/{r.body['id']}", client=ME).body["state"]) in ("done", "stopped") and st
            ),
            30,
            "the path's end",
        )
        api.call("POST", "/disable", client=ME)
    assert state == "done", (state, api.service.snapshot().stop_reason)


def test_re_docking_restarts_the_coverage(api: Live) -> None:
    """PUT /entry into the same hole takes the tip out of the lesion in one period: the coverage restarts
    (neither the tip's jump nor its path before it count), and the docked tip covers nothing."""
    api.call("POST", "/control", client=ME)
    assert api.call("PUT", "/entry", {"index": 0}, client=ME).status == 200  # a known start: docked
    wait_until(lambda: api.service.snapshot().tip_outside_lesion_m > 0.005, 3.0, "the tip docked")
    _into_the_lesion(api, 0.012)
    wait_until(lambda: api.call("GET", "/coverage").body["n_covered"] > 50, 3.0, "coverage from the path")
    assert api.call("PUT", "/entry", {"index": 0}, client=ME).status == 200
    wait_until(lambda: api.service.snapshot().tip_outside_lesion_m > 0.005, 3.0, "the tip docked again")
    time.sleep(0.4)  # several tracker sweeps after the re-dock
    body = api.call("GET", "/coverage").body
    assert body["n_covered"] == 0, body["n_covered"]
