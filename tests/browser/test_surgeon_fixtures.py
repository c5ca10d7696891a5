"""The surgeon's jog by gamepad and a drag through the lesion wall, in real Chromium, on a workstation
of their own (they move the tip to the lesion wall and switch fixtures: the shared one stays as the
other browser tests expect it)."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from tests.browser.conftest import browser_workstation
from tests.support.browser import (
    drag_gizmo,
    holder_kept_alive,
    open_viser_page,
    page_client_id,
    take_control_and_enable,
)
from tests.support.wait import wait_until
from workstation.scene.jog import view_axes


@pytest.fixture(scope="module")
def workstation() -> Iterator[Any]:
    yield from browser_workstation()


@pytest.fixture(scope="module")
def page(browser_context: Any, workstation: Any) -> Iterator[Any]:
    pg = open_viser_page(browser_context, workstation.control_url)
    yield pg
    pg.close()


def _camera(ws: Any, cid: int) -> tuple[np.ndarray, np.ndarray]:
    cam = ws.viewer._clients[cid].camera
    return np.asarray(cam.position), np.asarray(cam.look_at)


def _target(ws: Any) -> np.ndarray:
    return np.asarray(ws.service.snapshot().target_m, dtype=float)


def _still(ws: Any, window_s: float = 0.2) -> bool:
    """The target did not move over ``window_s``."""
    a = _target(ws)
    time.sleep(window_s)
    return float(np.linalg.norm(_target(ws) - a)) < 1e-9


#: A gamepad the page's script reads through ``navigator.getGamepads`` (Chromium offers no way to
#: plug in a device from a test): its buttons and axes are set from the test.
_FAKE_PAD = """() => {
  const pad = { id: "test pad", connected: true, axes: [0, 0, 0, 0],
                buttons: Array.from({ length: 8 }, () => ({ pressed: false, value: 0 })) };
  window.__sdmPad = pad;
  Object.defineProperty(navigator, "getGamepads", { value: () => [pad], configurable: true });
}"""
_PAD_SET = """([button, pressed, axis0]) => {
  window.__sdmPad.buttons[button] = { pressed: pressed, value: pressed ? 1 : 0 };
  window.__sdmPad.axes[0] = axis0;
}"""


def test_gamepad_jog_moves_the_target_only_with_a_shoulder_button_held(page: Any, workstation: Any) -> None:
    svc = workstation.service
    cid = page_client_id(page, workstation.viewer)
    with holder_kept_alive(svc):
        if svc.holder is None:
            take_control_and_enable(page, svc)
        page.evaluate(_FAKE_PAD)
        t0 = _target(workstation)
        page.evaluate(_PAD_SET, [4, False, 1.0])  # left stick right, no deadman button
        page.wait_for_timeout(600)
        assert float(np.linalg.norm(_target(workstation) - t0)) < 1e-9, "the stick moved the target without the deadman"
        pos, look = _camera(workstation, cid)
        right = view_axes(pos, look, np.asarray(workstation.viewer._clients[cid].camera.up_direction))[0]
        page.evaluate(_PAD_SET, [4, True, 1.0])  # the left shoulder button held
        wait_until(lambda: float(np.linalg.norm(_target(workstation) - t0)) > 1e-3, 10, "the target jogged", page)
        page.evaluate(_PAD_SET, [4, False, 1.0])  # released, the stick still deflected
        # The pad has no events: the page polls it every 50 ms (a loaded page later); then it stops.
        wait_until(lambda: _still(workstation), 5, "the target stopped after the release", page)
        t_rel = _target(workstation)
        moved = t_rel - t0
        assert float(moved @ right) / float(np.linalg.norm(moved)) > 0.99, (
            "the gamepad jog is not along the view's right"
        )
        page.wait_for_timeout(600)
        assert float(np.linalg.norm(_target(workstation) - t_rel)) < 1e-9, "the target moved after the release"
        page.evaluate(_PAD_SET, [4, False, 0.0])


def _settled(svc: Any, window_s: float = 0.3) -> bool:
    """The tip moved less than 2 µm over ``window_s``."""
    a = np.asarray(svc.snapshot().tip_m, dtype=float)
    time.sleep(window_s)
    return float(np.linalg.norm(np.asarray(svc.snapshot().tip_m, dtype=float) - a)) < 2e-6


def test_dragging_the_target_through_the_lesion_wall_leaves_the_tip_on_the_wall(page: Any, workstation: Any) -> None:
    """With ``tip_in_lesion`` (margin 0) on, a target dragged 4 mm out through the wall leaves the tip
    on the wall (within 0.1 mm) and the page's readout at 0.0x mm."""
    from workstation.control import FixtureSpec
    from workstation.core.surface import anatomy_lesion

    svc = workstation.service
    cid = page_client_id(page, workstation.viewer)
    wall = anatomy_lesion(svc.anatomy)
    with holder_kept_alive(svc):
        holder = svc.holder if svc.holder is not None else take_control_and_enable(page, svc)
        if not svc.snapshot().enabled:
            svc.enable(holder)
        tip = np.asarray(svc.snapshot().tip_m, dtype=float)
        c = wall.closest(tip[None])
        w, out = c.point_m[0], c.normal[0]  # the nearest wall point and the outward normal there
        drag_gizmo(page, w - 0.002 * out, cid)  # 2 mm inside the wall
        wait_until(
            lambda: svc.snapshot().tip_outside_lesion_m < -0.0015 and _settled(svc),
            30,
            "the tip 2 mm inside the lesion",
            page,
            state=lambda: (svc.snapshot().tip_outside_lesion_m, svc.snapshot().mode),
        )
        svc.set_fixtures(holder, FixtureSpec(tip_in_lesion_m=0.0))
        try:
            wait_until(lambda: "tip_in_lesion" in svc.snapshot().fixtures, 5, "the fixture on")
            drag_gizmo(page, w + 0.004 * out, cid)  # 4 mm outside: through the wall
            wait_until(lambda: _settled(svc), 30, "the tip at rest", page)
            snap = svc.snapshot()
            out_m = snap.tip_outside_lesion_m
            assert -1e-4 <= out_m <= 1e-5, f"the tip is {out_m * 1e3:.3f} mm out"
            assert float(np.linalg.norm(np.asarray(snap.tip_m) - w)) < 0.5e-3  # at the wall point the target crossed
            cell = page.locator("td", has_text="tip to lesion wall").first.locator("xpath=following-sibling::td[1]")
            wait_until(lambda: re.match(r"0\.0\d mm", cell.inner_text()) is not None, 20, "the readout at 0", page)
        finally:
            svc.set_fixtures(holder, FixtureSpec())
