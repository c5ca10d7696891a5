"""The workstation in real Chromium: page, rendering, a gizmo drag over viser's websocket, e-stop, lease.

The drag is sent through the page's own viser connection (``tests.support.browser.drag_gizmo``:
the messages the client sends when the transform gizmo is dragged), so the server sees the same
client, the same handlers and the same lease rules as for a mouse drag.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from tests.support.browser import (
    ARTIFACTS,
    click_button,
    drag_gizmo,
    holder_kept_alive,
    open_viser_page,
    page_client_id,
    side_target,
    take_control_and_enable,
)
from tests.support.wait import wait_until


@pytest.fixture(scope="module")
def url(workstation: Any) -> str:
    return str(workstation.control_url)


@pytest.fixture(scope="module")
def page_a(browser_context: Any, url: str, workstation: Any) -> Any:
    with holder_kept_alive(workstation.service):  # not the deadman's tests (test_gui_deadman.py)
        yield open_viser_page(browser_context, url)


def test_page_loads_and_renders_the_robot(page_a: Any) -> None:
    assert "SDM workstation" in page_a.content()
    for i in range(15):  # viser's lighting fades in; keep the page busy meanwhile
        page_a.mouse.move(300 + 20 * i, 350 + 5 * i)
        time.sleep(0.15)
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "workstation.png"
    page_a.screenshot(path=str(shot))
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), dtype=float)
    scene = img[:, :700]  # left of the GUI panel: only the 3D canvas
    assert scene.std() > 5.0, f"the canvas looks blank (std {scene.std():.2f})"
    dark = np.mean(scene < 200)  # the white background vs the robot, tool and cup
    assert dark > 0.002, f"too few drawn pixels ({dark:.4%})"


def test_drag_moves_the_tip_while_the_rcm_holds(page_a: Any, workstation: Any) -> None:
    svc = workstation.service
    me = take_control_and_enable(page_a, svc)
    start = svc.snapshot()
    target = side_target(start, 0.004)
    t_sent = time.monotonic()
    drag_gizmo(page_a, target, page_client_id(page_a, workstation.viewer))

    def reference_moved() -> bool:
        return float(np.linalg.norm(svc.snapshot().reference_m - start.reference_m)) > 1e-5

    wait_until(reference_moved, 15, "the reference")
    t_moved = time.monotonic()
    page_latency_s = t_moved - t_sent
    latency_s = t_moved - workstation.viewer.gizmo_event_t  # from the server receiving the drag
    wait_until(lambda: float(np.linalg.norm(svc.snapshot().model_tip_m - target)) < 1e-4, 20, "the tip at the target")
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


def test_estop_stops_motion(page_a: Any, workstation: Any) -> None:
    svc = workstation.service
    assert svc.holder is not None
    # 8 mm take 20 s: time to press the button on a software-rendered page of a loaded machine
    svc.update_settings(svc.holder, tip_speed_max_m_s=0.0004)
    target = side_target(svc.snapshot(), -0.008)
    me = page_client_id(page_a, workstation.viewer)
    drag_gizmo(page_a, target, me)
    wait_until(lambda: svc.snapshot().mode == "tracking", 20, "tracking")
    time.sleep(0.1)
    click_button(page_a, "E-STOP")
    wait_until(lambda: svc.snapshot().estop, 10, "the e-stop")
    q_stop = np.array(svc.snapshot().q)
    time.sleep(0.5)
    snap = svc.snapshot()
    np.testing.assert_array_equal(snap.q, q_stop)
    assert snap.mode == "estop" and not snap.enabled
    assert float(np.linalg.norm(snap.model_tip_m - target)) > 5e-4  # stopped short of the target
    page_a.get_by_text("E-STOP latched").wait_for(timeout=20_000)
    drag_gizmo(page_a, target + 0.001, me)  # still latched: no motion
    time.sleep(0.3)
    np.testing.assert_array_equal(svc.snapshot().q, q_stop)


def test_second_client_cannot_command(page_a: Any, browser_context: Any, url: str, workstation: Any) -> None:
    svc = workstation.service
    holder = svc.holder
    assert holder is not None
    svc.update_settings(holder, tip_speed_max_m_s=0.02)
    click_button(page_a, "Reset e-stop")
    wait_until(lambda: not svc.snapshot().estop, 10, "the e-stop reset")
    page_a.get_by_role("checkbox").first.click()  # not check(): the box shows the server's state, late
    wait_until(lambda: svc.snapshot().enabled, 20, "motion enabled")
    page_b = open_viser_page(browser_context, url)
    page_b.get_by_text(f"held by {holder}").wait_for(timeout=20_000)  # told who has control
    click_button(page_b, "Take control")
    page_b.get_by_text("Refused").wait_for(timeout=20_000)
    assert svc.holder == holder
    before = svc.snapshot()
    drag_gizmo(page_b, side_target(before, 0.003), page_client_id(page_b, workstation.viewer))
    time.sleep(0.4)
    after = svc.snapshot()
    np.testing.assert_array_equal(after.target_m, before.target_m)
    np.testing.assert_array_equal(after.reference_m, before.reference_m)  # (q may creep: null-space posture)
    page_b.get_by_text(f"Control is held by {holder}.").wait_for(timeout=20_000)  # the notification
    # the holder's tab closes: control is released and motion stops
    page_a.close()
    wait_until(lambda: svc.holder is None, 20, "the lease released on disconnect")
    # The loop applies the disable at its next period and publishes it in that period's snapshot.
    wait_until(lambda: not svc.snapshot().enabled, 2, "motion disabled with the lease")
    page_b.get_by_text("free").first.wait_for(timeout=20_000)
    page_b.close()
