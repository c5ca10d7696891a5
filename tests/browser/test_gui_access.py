"""Who may do what in the 3D page, in real Chromium: a page without the token (or with a wrong one)
is view only — scene, state and the E-STOP, no other control, and what it sends anyway is refused
on the server; the token is remembered for the tab's session and kept out of the address bar;
each authorized page drags its own gizmo (one client's drag never moves another's target); GUI
targets get the reach check; only the holder resets an e-stop."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from viser import _messages as vm

from tests.support.browser import (
    click_button,
    drag_gizmo,
    holder_kept_alive,
    open_viser_page,
    page_client_id,
    send,
    side_target,
    take_control_and_enable,
)
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY

CONTROLS = ("Take control", "Release control", "Reset e-stop", "Re-dock", "Run lesion path", "Stop path", "Record")


@pytest.fixture(autouse=True)
def _neutral(workstation: Any) -> Iterator[None]:
    """No holder, no e-stop before and after each test; heartbeats for the holder meanwhile (the
    deadman has its own tests)."""
    svc = workstation.service

    def reset() -> None:
        if svc.holder is not None:
            svc.client_disconnected(svc.holder)
        if svc.snapshot().estop:
            svc.take_control("test-reset")
            svc.reset_estop("test-reset")
            svc.release_control("test-reset")

    reset()
    with holder_kept_alive(svc):
        yield
    reset()


def _lesion_click(page: Any) -> None:
    R, c = DEFAULT_ANATOMY.lesion_frame()
    origin, direction = c - 0.2 * R[:, 2], R[:, 2]
    send(
        page,
        vm.SceneNodeClickMessage(
            name="/anatomy/lesion",
            instance_index=None,
            ray_origin=tuple(float(v) for v in origin),
            ray_direction=tuple(float(v) for v in direction),
            screen_pos=(0.5, 0.5),
            modifier=None,
        ),
    )


@pytest.mark.parametrize("token", [None, "wrong-token-" + "x" * 32])
def test_a_page_without_the_token_is_view_only_but_has_the_estop(
    browser_context: Any, workstation: Any, token: str | None
) -> None:
    svc = workstation.service
    url = workstation.url + ("" if token is None else f"?token={token}")
    viewer = open_viser_page(browser_context, url, control=False)
    holder = open_viser_page(browser_context, workstation.control_url)
    try:
        viewer.get_by_text("View only").first.wait_for(timeout=20_000)
        for name in CONTROLS:
            assert viewer.get_by_role("button", name=name, exact=True).count() == 0, name
        assert viewer.get_by_role("checkbox").count() == 0 and viewer.get_by_role("slider").count() == 0
        me = page_client_id(viewer, workstation.viewer)
        assert not workstation.access.grant(me).authorized
        # what a crafted page would send anyway: refused on the server
        holder_name = f"client {page_client_id(holder, workstation.viewer)}"
        svc.take_control(holder_name)
        svc.enable(holder_name)
        before = svc.snapshot()
        for owner in ("", me, holder_name.split()[1]):
            drag_gizmo(viewer, side_target(before, 0.003), owner)
        _lesion_click(viewer)
        time.sleep(0.5)
        after = svc.snapshot()
        np.testing.assert_allclose(after.target_m, before.target_m, atol=1e-5)  # not 3 mm away
        np.testing.assert_allclose(after.reference_m, before.reference_m, atol=1e-5)
        assert svc.holder == holder_name and after.enabled
        # the E-STOP is open to every viewer, like a physical button
        click_button(viewer, "E-STOP")
        wait_until(lambda: svc.snapshot().estop, 20, "the e-stop latched", viewer)
        assert svc.estop_by == f"client {me}" and not svc.snapshot().enabled
        viewer.get_by_text("E-STOP latched").first.wait_for(timeout=20_000)
    finally:
        viewer.close()
        holder.close()


def test_the_token_is_kept_for_the_tabs_session_and_out_of_the_address_bar(
    browser_context: Any, workstation: Any
) -> None:
    page = open_viser_page(browser_context, workstation.control_url)
    other = None
    try:
        assert "token" not in page.url and workstation.token not in page.url
        assert page.evaluate("() => sessionStorage.getItem('sdm-workstation-token')") == workstation.token
        page.reload()
        page.get_by_role("button", name="Take control").wait_for(timeout=20_000)  # still authorized
        assert workstation.access.grant(page_client_id(page, workstation.viewer)).authorized
        other = open_viser_page(browser_context, workstation.url, control=False)  # a new tab: its own session
        assert not workstation.access.grant(page_client_id(other, workstation.viewer)).authorized
    finally:
        page.close()
        if other is not None:
            other.close()


def test_each_page_drags_its_own_gizmo(browser_context: Any, workstation: Any) -> None:
    svc = workstation.service
    a = open_viser_page(browser_context, workstation.control_url)
    b = open_viser_page(browser_context, workstation.control_url)
    try:
        id_a, id_b = page_client_id(a, workstation.viewer), page_client_id(b, workstation.viewer)
        svc.take_control(f"client {id_a}")  # as a's button does (two software-rendered pages click slowly)
        svc.enable(f"client {id_a}")
        start = svc.snapshot()
        # b (authorized, not the holder) drags its own gizmo, and one of a's by name: nothing moves
        drag_gizmo(b, side_target(start, 0.003), id_b)
        drag_gizmo(b, side_target(start, 0.003), id_a)
        time.sleep(0.5)
        np.testing.assert_allclose(svc.snapshot().target_m, start.target_m, atol=1e-5)  # not 3 mm away
        # a's drag moves the target; b's gizmo follows it, a's own stays where a put it
        goal = side_target(start, 0.002)
        drag_gizmo(a, goal, id_a)
        wait_until(lambda: float(np.linalg.norm(svc.snapshot().target_m - goal)) < 1e-9, 20, "a's target", a)
        gizmos = workstation.viewer._gizmos
        wait_until(lambda: float(np.linalg.norm(gizmos[id_b].handle.position - goal)) < 1e-9, 20, "b's gizmo", b)
        np.testing.assert_allclose(gizmos[id_a].handle.position, goal, atol=1e-9)
    finally:
        a.close()
        b.close()


def test_gui_targets_get_the_reach_check(browser_context: Any, workstation: Any) -> None:
    svc = workstation.service
    page = open_viser_page(browser_context, workstation.control_url)
    try:
        take_control_and_enable(page, svc)
        me = page_client_id(page, workstation.viewer)
        before = svc.snapshot()
        far = side_target(before, 0.3)  # 30 cm beside the tip: beyond the tool's reach
        drag_gizmo(page, far, me)
        page.get_by_text("Target refused").first.wait_for(timeout=20_000)
        page.get_by_text("beyond the tool's reach").first.wait_for(timeout=20_000)
        time.sleep(0.3)
        np.testing.assert_allclose(svc.snapshot().target_m, before.target_m, atol=1e-5)  # not 30 cm away
        gizmo = workstation.viewer._gizmos[me]
        wait_until(lambda: float(np.linalg.norm(gizmo.handle.position - before.target_m)) < 1e-5, 10, "put back")
    finally:
        page.close()


def test_only_the_holder_resets_an_estop(browser_context: Any, workstation: Any) -> None:
    svc = workstation.service
    a = open_viser_page(browser_context, workstation.control_url)
    b = open_viser_page(browser_context, workstation.control_url)
    try:
        holder = f"client {page_client_id(a, workstation.viewer)}"
        svc.take_control(holder)  # as a's button does (two software-rendered pages click slowly)
        svc.enable(holder)
        click_button(b, "E-STOP")
        wait_until(lambda: svc.snapshot().estop, 20, "the e-stop", b)
        click_button(b, "Reset e-stop")  # b has the token but not the lease
        b.get_by_text("Refused").first.wait_for(timeout=20_000)
        assert svc.snapshot().estop
        click_button(a, "Reset e-stop")
        wait_until(lambda: not svc.snapshot().estop, 20, "the holder's reset", a)
    finally:
        a.close()
        b.close()
