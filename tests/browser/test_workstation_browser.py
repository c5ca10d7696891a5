"""The workstation in real Chromium: page, rendering, a gizmo drag over viser's websocket, e-stop, lease.

The drag is sent through the page's own viser connection: viser's client keeps its websocket in
a Web Worker and hands it outgoing messages as ``worker.postMessage({type: "send", message})``;
an init script remembers that worker, and the test posts the messages the client sends when the
transform gizmo is dragged (drag start, update, drag end). The server sees the same client, the
same handlers and the same lease rules as for a mouse drag.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from viser import _messages as vm

#: Remembers the worker that viser's client talks to (its websocket lives in that worker).
_REMEMBER_WORKER = """
(() => {
  const post = Worker.prototype.postMessage;
  Worker.prototype.postMessage = function (...args) {
    window.__viserWorker = this;
    return post.apply(this, args);
  };
})();
"""

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


class Page:
    """One browser tab = one viser client, with a handle on its websocket to the server."""

    def __init__(self, ctx: Any, url: str) -> None:
        self.page = ctx.new_page()
        self.page.add_init_script(_REMEMBER_WORKER)
        self.page.goto(url)
        self.page.wait_for_selector("canvas", timeout=20_000)
        self.page.get_by_role("button", name="Take control").wait_for(timeout=20_000)
        assert self.page.evaluate("() => window.__viserWorker !== undefined")

    def send(self, msg: vm.Message) -> None:
        """Send ``msg`` as this page's viser client does."""
        self.page.evaluate(
            "m => window.__viserWorker.postMessage({type: 'send', message: m})", msg.as_serializable_dict()
        )

    def drag_gizmo(self, position_m: np.ndarray) -> None:
        """What viser's client sends for a drag of the target gizmo ending at ``position_m``."""
        self.send(vm.TransformControlsDragStartMessage(name="/target"))
        p = tuple(float(v) for v in position_m)
        self.send(vm.TransformControlsUpdateMessage(name="/target", wxyz=(1.0, 0.0, 0.0, 0.0), position=p))
        self.send(vm.TransformControlsDragEndMessage(name="/target"))

    def click(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).click()


def _wait(cond: Callable[[], bool], timeout_s: float, what: str, page: Any = None) -> None:
    """Poll ``cond``; with a page, wait through Playwright so its event callbacks run meanwhile."""
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        if page is not None:
            page.wait_for_timeout(20)
        else:
            time.sleep(0.02)


@pytest.fixture(scope="module")
def url(workstation: Any) -> str:
    return f"http://127.0.0.1:{workstation.port}"


@pytest.fixture(scope="module")
def page_a(browser_context: Any, url: str) -> Page:
    return Page(browser_context, url)


def _side_target(snap: Any, dist_m: float) -> np.ndarray:
    axis = np.asarray(snap.entry_axis)
    side = np.cross(axis, [0.0, 1.0, 0.0])
    return np.asarray(snap.model_tip_m) + dist_m * side / np.linalg.norm(side)


def test_page_loads_and_renders_the_robot(page_a: Page) -> None:
    pg = page_a.page
    assert "SDM workstation" in pg.content()
    for i in range(15):  # viser's lighting fades in; keep the page busy meanwhile
        pg.mouse.move(300 + 20 * i, 350 + 5 * i)
        time.sleep(0.15)
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "workstation.png"
    pg.screenshot(path=str(shot))
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    scene = img[:, :700]  # left of the GUI panel: only the 3D canvas
    assert scene.std() > 5.0, f"the canvas looks blank (std {scene.std():.2f})"
    dark = np.mean(scene < 200)  # the white background vs the robot, tool and cup
    assert dark > 0.002, f"too few drawn pixels ({dark:.4%})"


def test_drag_moves_the_tip_while_the_rcm_holds(page_a: Page, workstation: Any) -> None:
    svc = workstation.service
    page_a.click("Take control")
    _wait(lambda: svc.holder is not None, 20, "the lease")
    me = svc.holder
    page_a.page.get_by_role("checkbox").first.check()
    _wait(lambda: svc.snapshot().enabled, 20, "motion enabled")
    start = svc.snapshot()
    target = _side_target(start, 0.004)
    t_sent = time.monotonic()
    page_a.drag_gizmo(target)
    _wait(lambda: float(np.linalg.norm(svc.snapshot().reference_m - start.reference_m)) > 1e-5, 15, "the reference")
    t_moved = time.monotonic()
    page_latency_s = t_moved - t_sent
    latency_s = t_moved - workstation.viewer.gizmo_event_t  # from the server receiving the drag
    _wait(lambda: float(np.linalg.norm(svc.snapshot().model_tip_m - target)) < 1e-4, 20, "the tip at the target")
    snap = svc.snapshot()
    # every period from the drag's start to ``snap`` (the ring holds 32 s at 125 Hz)
    seen = [s for s in svc.snapshots_since(start.seq) if s.seq <= snap.seq]
    assert [s.seq for s in seen] == list(range(start.seq + 1, snap.seq + 1))
    rcm_seen = [s.rcm_distance_m for s in seen]
    assert snap.holder == me and snap.status == "solved"
    np.testing.assert_allclose(snap.target_m, target, atol=1e-9)
    assert float(np.linalg.norm(snap.tip_m - target)) < 1e-3  # the plant's tip, 4 mm away at the start
    assert len(rcm_seen) > 20 and max(rcm_seen) <= snap.eps_m
    # Latencies are printed only (a timing bound would flake on a loaded machine):
    # benchmarks/loop_jitter.py measures drag → robot against the 50 ms target.
    print(
        f"\ndrag received → reference moving: {latency_s * 1e3:.1f} ms (from the page's post: "
        f"{page_latency_s * 1e3:.0f} ms); RCM max {max(rcm_seen) * 1e3:.4f} mm"
    )


def test_estop_stops_motion(page_a: Page, workstation: Any) -> None:
    svc = workstation.service
    assert svc.holder is not None
    svc.update_settings(svc.holder, tip_speed_max_m_s=0.001)  # 8 mm take 8 s: time to press the button
    target = _side_target(svc.snapshot(), -0.008)
    page_a.drag_gizmo(target)
    _wait(lambda: svc.snapshot().mode == "tracking", 20, "tracking")
    time.sleep(0.1)
    page_a.click("E-STOP")
    _wait(lambda: svc.snapshot().estop, 10, "the e-stop")
    q_stop = np.array(svc.snapshot().q)
    time.sleep(0.5)
    snap = svc.snapshot()
    np.testing.assert_array_equal(snap.q, q_stop)
    assert snap.mode == "estop" and not snap.enabled
    assert float(np.linalg.norm(snap.model_tip_m - target)) > 5e-4  # stopped short of the target
    page_a.page.get_by_text("E-STOP latched").wait_for(timeout=20_000)
    page_a.drag_gizmo(target + 0.001)  # still latched: no motion
    time.sleep(0.3)
    np.testing.assert_array_equal(svc.snapshot().q, q_stop)


def test_second_client_cannot_command(page_a: Page, browser_context: Any, url: str, workstation: Any) -> None:
    svc = workstation.service
    holder = svc.holder
    assert holder is not None
    svc.update_settings(holder, tip_speed_max_m_s=0.02)
    page_a.click("Reset e-stop")
    _wait(lambda: not svc.snapshot().estop, 10, "the e-stop reset")
    page_a.page.get_by_role("checkbox").first.check()
    _wait(lambda: svc.snapshot().enabled, 20, "motion enabled")
    page_b = Page(browser_context, url)
    page_b.page.get_by_text(f"held by {holder}").wait_for(timeout=20_000)  # told who has control
    page_b.click("Take control")
    page_b.page.get_by_text("Refused").wait_for(timeout=20_000)
    assert svc.holder == holder
    before = svc.snapshot()
    page_b.drag_gizmo(_side_target(before, 0.003))
    time.sleep(0.4)
    after = svc.snapshot()
    np.testing.assert_array_equal(after.target_m, before.target_m)
    np.testing.assert_array_equal(after.reference_m, before.reference_m)  # (q may creep: null-space posture)
    page_b.page.get_by_text(f"Control is held by {holder}.").wait_for(timeout=20_000)  # the notification
    # the holder's tab closes: control is released and motion stops
    page_a.page.close()
    _wait(lambda: svc.holder is None, 20, "the lease released on disconnect")
    # The loop applies the disable at its next period and publishes it in that period's snapshot.
    _wait(lambda: not svc.snapshot().enabled, 2, "motion disabled with the lease")
    page_b.page.get_by_text("free").first.wait_for(timeout=20_000)
    page_b.page.close()
