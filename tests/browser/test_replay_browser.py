"""Recordings in real Chromium: the replay page (viser's own client, ``?playbackPath=``) and the
self-contained HTML from ``file://`` both animate: two screenshots a second apart differ.

One workstation with the API and a recordings folder; a recording of ~4 s while the tip moves
to a target and back is made through the REST API, then replayed.
"""

from __future__ import annotations

import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support.browser import ARTIFACTS, holder_kept_alive, side_target
from tests.support.net import free_port
from tests.support.wait import wait_until

TOKEN = "replay-test-token-0123456789"
VIEWPORT = {"width": 640, "height": 440}


def _api(ws: Any, method: str, path: str) -> Any:
    import json

    req = urllib.request.Request(
        f"{ws.api.url}/api/v1{path}", method=method, headers={"Authorization": f"Bearer {TOKEN}"}
    )
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory, browser_context: Any) -> Iterator[tuple[Any, dict[str, Any]]]:
    """A recording made with the GUI's Record / Stop recording buttons (the status line shows
    the elapsed time and size meanwhile), checked through the API."""
    from workstation.app.serve import start_workstation

    folder = tmp_path_factory.mktemp("recordings")
    ws = start_workstation(port=free_port(), rate_hz=125.0, api_port=0, token=TOKEN, recordings_dir=str(folder))
    gui = browser_context.new_page()
    gui.set_viewport_size({"width": 900, "height": 600})
    try:
        gui.goto(ws.control_url)  # recording is for pages with the token
        gui.get_by_role("button", name="Record", exact=True).click(timeout=60_000)
        wait_until(
            lambda: ws.recordings.active is not None, 20, "the GUI's Record to start a recording", gui, poll_s=0.05
        )
        rec = _api(ws, "GET", f"/recordings/{ws.recordings.active.id}")
        assert rec["state"] == "recording" and rec["started_by"].startswith("client ")
        svc = ws.service
        svc.take_control("test")
        with holder_kept_alive(svc):  # the deadman: this test's holder beats from here
            svc.enable("test")
            start = svc.snapshot()
            target = side_target(start, 0.012)
            svc.set_target("test", target)
            wait_until(
                lambda: float(np.linalg.norm(svc.snapshot().model_tip_m - target)) < 2e-4, 20, "the tip at the target"
            )
            svc.set_target("test", start.model_tip_m)
            wait_until(lambda: svc.snapshot().t_s - start.t_s > 4.0, 20, "4 s of recording")
        status = gui.locator("p", has_text="MB telemetry").first
        status.wait_for(timeout=20_000)
        assert rec["id"] in status.inner_text() and "MB telemetry" in status.inner_text()
        gui.get_by_role("button", name="Stop recording", exact=True).click(timeout=30_000)
        wait_until(lambda: ws.recordings.active is None, 30, "the GUI's Stop recording to stop it", gui, poll_s=0.05)
        # its files are written after that: until then the API says "recording", never "failed"
        states: list[str] = []

        def finished() -> bool:
            states.append(_api(ws, "GET", f"/recordings/{rec['id']}")["state"])
            return states[-1] != "recording"

        wait_until(finished, 60, "the recording's files to be written", gui, poll_s=0.05)
        assert set(states) <= {"recording", "done"}, states
        done = _api(ws, "GET", f"/recordings/{rec['id']}")
        svc.disable("test")
        assert done["state"] == "done" and "scene.viser" in done["files"], done
        gui.close()
        yield ws, done
    finally:
        if not gui.is_closed():
            gui.close()
        ws.close()


def _clip(box: dict[str, float]) -> dict[str, float]:
    """The middle of ``box`` (the 3D view, below the notification in its top-left corner, above
    the playback bar)."""
    return {
        "x": box["x"] + 0.25 * box["width"],
        "y": box["y"] + 0.36 * box["height"],
        "width": 0.55 * box["width"],
        "height": 0.52 * box["height"],
    }


def _gray(png: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)


def _changed(a: bytes, b: bytes) -> float:
    """Fraction of pixels whose gray level differs by more than 8."""
    return float(np.mean(np.abs(_gray(a) - _gray(b)) > 8))


def _playback_time_s(frame: Any) -> float:
    """The playback bar's time [s] (its first numeric input; the speed box reads "1x")."""
    values = frame.locator("input").evaluate_all("els => els.map(e => e.value)")
    for v in values:
        try:
            return float(v)
        except ValueError:
            continue
    return -1.0


def _check_animates(page: Any, frame: Any, box: dict[str, float], name: str) -> None:
    """Playing: two screenshots 1–5 s apart differ. Paused (the playback bar's button): two a
    second apart do not — so the difference is the recording playing, not the lights fading in."""
    clip = _clip(box)
    # viser fades its lights in over the first second or so: start once 1.5 s have played.
    wait_until(lambda: _playback_time_s(frame) >= 1.5, 60, "1.5 s of playback", page, poll_s=0.05)
    a = page.screenshot(clip=clip)
    page.wait_for_timeout(1000)
    b = page.screenshot(clip=clip)
    for _ in range(8):  # a starved software renderer can skip a second: give it up to 5 s in all
        if _changed(a, b) > 0.0005:
            break
        page.wait_for_timeout(500)
        b = page.screenshot(clip=clip)
    frame.locator("button:has(svg.tabler-icon-player-pause-filled)").click()
    frame.locator("svg.tabler-icon-player-play-filled").wait_for(timeout=10_000)
    page.wait_for_timeout(500)  # a frame rendered before the pause may still be on its way
    c = page.screenshot(clip=clip)
    page.wait_for_timeout(1000)
    d = page.screenshot(clip=clip)
    ARTIFACTS.mkdir(exist_ok=True)
    for k, png in enumerate((a, b, c, d)):
        (ARTIFACTS / f"{name}-{k}.png").write_bytes(png)
    drawn = float(np.mean(_gray(a) < 245))  # the white background vs the robot and the tool
    assert drawn > 0.01, f"the 3D view looks blank ({drawn:.2%} drawn pixels)"
    playing, paused = _changed(a, b), _changed(c, d)
    assert playing > 0.0005, f"the replay does not animate ({playing:.4%} of the pixels changed in 5 s)"
    assert paused < playing / 10, f"paused, the view still changes ({paused:.4%} vs {playing:.4%} playing)"
    print(f"\n{name}: {playing:.3%} of the pixels changed playing, {paused:.3%} in 1 s paused")


def test_replay_page_animates(browser_context: Any, recorded: tuple[Any, dict[str, Any]]) -> None:
    ws, rec = recorded
    page = browser_context.new_page()
    page.set_viewport_size(VIEWPORT)  # small: SwiftShader renders every frame on the CPU
    loaded: list[str] = []
    page.on("console", lambda m: loaded.append(m.text) if "File loaded" in m.text else None)
    try:
        page.goto(f"{ws.api.url}{rec['replay_url']}?token={TOKEN}")
        page.wait_for_selector("#player:not([hidden])", timeout=20_000)
        page.frame_locator("#player").locator("canvas").first.wait_for(timeout=30_000)
        wait_until(lambda: bool(loaded), 30, "viser's client to load the .viser file", page, poll_s=0.05)
        assert rec["id"] in page.inner_text("header") and "telemetry.mcap" in page.inner_text("#downloads")
        _check_animates(page, page.frame_locator("#player"), page.locator("#player").bounding_box(), "replay-page")
    finally:
        page.close()


def test_exported_html_plays_from_disk(
    browser_context: Any, recorded: tuple[Any, dict[str, Any]], tmp_path: Path
) -> None:
    ws, rec = recorded
    html = tmp_path / "replay.html"
    req = urllib.request.Request(f"{ws.api.url}{rec['downloads']['replay.html']}?token={TOKEN}")
    with urllib.request.urlopen(req, timeout=60) as r:
        html.write_bytes(r.read())
    page = browser_context.new_page()
    page.set_viewport_size(VIEWPORT)  # small: SwiftShader renders every frame on the CPU
    loaded: list[str] = []
    page.on("console", lambda m: loaded.append(m.text) if "Embedded data loaded" in m.text else None)
    try:
        page.goto(html.as_uri())
        page.locator("canvas").first.wait_for(timeout=30_000)
        wait_until(lambda: bool(loaded), 30, "the embedded recording to load", page, poll_s=0.05)
        vp = page.viewport_size
        box = {"x": 0, "y": 0, "width": vp["width"], "height": vp["height"]}
        _check_animates(page, page, box, "replay-file")
    finally:
        page.close()


def test_landing_page_shows_the_state_and_links(browser_context: Any, recorded: tuple[Any, dict[str, Any]]) -> None:
    """The API's landing page in Chromium: with the token it shows the live state (an e-stop
    appears within its polling), links to the 3D view, the docs and the recordings."""
    ws, rec = recorded
    page = browser_context.new_page()
    try:
        page.goto(f"{ws.api.url}/?token={TOKEN}")
        wait_until(lambda: page.locator("#mode").inner_text() not in ("–", ""), 20, "the state", page, poll_s=0.05)
        assert page.locator("#estop").inner_text() == "clear"
        assert page.locator("#holder").inner_text() == (ws.service.holder or "nobody")
        assert page.locator("#scene-link").get_attribute("href") == f"http://127.0.0.1:{ws.port}/?token={TOKEN}"
        assert page.locator("a[href='/docs']").count() >= 1
        wait_until(
            lambda: rec["id"] in page.locator("#recording-list").inner_text(), 20, "the recording", page, poll_s=0.05
        )
        ws.service.estop()
        wait_until(lambda: page.locator("#estop").inner_text() == "LATCHED", 20, "the e-stop shown", page, poll_s=0.05)
        assert page.locator("#mode").inner_text().startswith("estop")
    finally:
        holder = ws.service.holder
        if holder is None:
            ws.service.take_control("landing-test")
        ws.service.reset_estop(holder or "landing-test")
        if holder is None:
            ws.service.release_control("landing-test")
        page.close()
