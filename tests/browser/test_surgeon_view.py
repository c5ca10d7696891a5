"""The surgeon's view in real Chromium: the page opens on the surgical site, the view buttons move
this page's camera, and the keyboard jog moves the target only while the deadman key (Space) is
held, in the view's frame, and stops on release; a view-only page cannot jog. Leaves the shared
workstation released and disabled."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest

from tests.support.browser import holder_kept_alive, open_viser_page, page_client_id, take_control_and_enable
from tests.support.wait import wait_until
from workstation.scene.jog import JOG_SPEED_M_S, view_axes
from workstation.scene.views import BEHIND, ROBOT, SHAFT, SITE, VIEW_NAMES


def _camera(ws: Any, cid: int) -> tuple[np.ndarray, np.ndarray]:
    cam = ws.viewer._clients[cid].camera
    return np.asarray(cam.position), np.asarray(cam.look_at)


def _at_view(ws: Any, cid: int, name: str) -> bool:
    view = ws.viewer.graph.views(ws.service.snapshot())[name]
    pos, look = _camera(ws, cid)
    return float(np.linalg.norm(pos - view.position)) < 1e-3 and float(np.linalg.norm(look - view.look_at)) < 1e-3


def _in_view(ws: Any, cid: int, point: np.ndarray) -> float:
    """The angle of ``point`` off the camera's axis, as a fraction of the half vertical field of view."""
    cam = ws.viewer._clients[cid].camera
    pos, look = np.asarray(cam.position), np.asarray(cam.look_at)
    f = (look - pos) / np.linalg.norm(look - pos)
    d = (point - pos) / np.linalg.norm(point - pos)
    return math.acos(max(-1.0, min(1.0, float(f @ d)))) / (cam.fov / 2)


@pytest.fixture(scope="module")
def page(browser_context: Any, workstation: Any) -> Any:
    pg = open_viser_page(browser_context, workstation.control_url)
    yield pg
    svc = workstation.service
    holder = svc.holder
    if holder is not None:
        svc.disable(holder)
        svc.release_control(holder)
    pg.close()


def test_the_page_opens_on_the_surgical_site(page: Any, workstation: Any) -> None:
    cid = page_client_id(page, workstation.viewer)
    wait_until(lambda: _at_view(workstation, cid, SITE), 20, "the camera at the site view", page)
    snap = workstation.service.snapshot()
    anatomy = workstation.service.anatomy
    pos, _ = _camera(workstation, cid)
    lesion = workstation.viewer.graph.lesion_center
    for name, p in (("RCM", snap.rcm_m), ("tip", snap.tip_m), ("lesion", lesion), ("cup", anatomy.cup_center_m)):
        assert _in_view(workstation, cid, np.asarray(p)) < 0.8, f"the {name} is not in the site view"
    # the cup fills a good part of the view: its diameter subtends > 1/5 of the vertical field of view
    cam = workstation.viewer._clients[cid].camera
    dist = float(np.linalg.norm(np.asarray(anatomy.cup_center_m) - pos))
    assert 2 * math.atan(anatomy.cup_outer_diameter_m / 2 / dist) > cam.fov / 5


def test_the_view_buttons_move_the_camera(page: Any, workstation: Any) -> None:
    cid = page_client_id(page, workstation.viewer)
    seen = []
    for name in (SHAFT, BEHIND, ROBOT, SITE):
        # no wait for "navigations" after the click: software-rendered frames of a loaded machine take seconds
        page.get_by_role("button", name=name, exact=True).click(no_wait_after=True, timeout=60_000)
        wait_until(lambda n=name: _at_view(workstation, cid, n), 20, f"the camera at the {name!r} view", page)
        seen.append(_camera(workstation, cid)[0])
    assert len(VIEW_NAMES) == 4
    assert min(float(np.linalg.norm(a - b)) for i, a in enumerate(seen) for b in seen[i + 1 :]) > 0.02


#: Keys go to the page's body (not to a GUI button that had the focus).
_UNFOCUS = "() => { if (document.activeElement) document.activeElement.blur(); }"


def _target(ws: Any) -> np.ndarray:
    return np.asarray(ws.service.snapshot().target_m, dtype=float)


def test_keyboard_jog_moves_the_target_only_with_the_deadman_held(page: Any, workstation: Any) -> None:
    svc = workstation.service
    cid = page_client_id(page, workstation.viewer)
    with holder_kept_alive(svc):
        take_control_and_enable(page, svc)
        page.evaluate(_UNFOCUS)
        t0 = _target(workstation)
        page.keyboard.down("KeyD")  # no deadman: nothing
        page.wait_for_timeout(600)
        page.keyboard.up("KeyD")
        assert float(np.linalg.norm(_target(workstation) - t0)) < 1e-9, "the target moved without the deadman"

        pos, look = _camera(workstation, cid)
        right = view_axes(pos, look, np.asarray(workstation.viewer._clients[cid].camera.up_direction))[0]
        page.keyboard.down("Space")
        page.keyboard.down("KeyD")
        t_start = time.monotonic()
        wait_until(lambda: float(np.linalg.norm(_target(workstation) - t0)) > 1e-3, 10, "the target jogged", page)
        page.wait_for_timeout(300)
        page.keyboard.up("Space")  # release the deadman with D still held: the target stops at once
        t_held = time.monotonic() - t_start
        page.wait_for_timeout(150)
        t_rel = _target(workstation)
        moved = t_rel - t0
        dist = float(np.linalg.norm(moved))
        assert float(moved @ right) / dist > 0.99, "the jog is not along the view's right"
        assert dist <= JOG_SPEED_M_S * (t_held + 0.1) + 1e-4, f"jogged {dist * 1e3:.2f} mm in {t_held:.2f} s"
        page.wait_for_timeout(600)
        page.keyboard.up("KeyD")
        assert float(np.linalg.norm(_target(workstation) - t_rel)) < 1e-9, "the target moved after the release"
        print(f"\njog: {dist * 1e3:.2f} mm in {t_held:.2f} s held ({JOG_SPEED_M_S * 1e3:.0f} mm/s)")


def test_a_view_only_page_cannot_jog(browser_context: Any, workstation: Any, page: Any) -> None:
    svc = workstation.service
    viewer_page = open_viser_page(browser_context, workstation.url, control=False)
    try:
        with holder_kept_alive(svc):
            if svc.holder is None:
                take_control_and_enable(page, svc)
            t0 = _target(workstation)
            viewer_page.evaluate(_UNFOCUS)
            viewer_page.keyboard.down("Space")
            viewer_page.keyboard.down("KeyD")
            viewer_page.wait_for_timeout(800)
            viewer_page.keyboard.up("KeyD")
            viewer_page.keyboard.up("Space")
            assert float(np.linalg.norm(_target(workstation) - t0)) < 1e-9, "a view-only page jogged the target"
    finally:
        viewer_page.close()
