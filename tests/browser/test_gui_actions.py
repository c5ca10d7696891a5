"""More of the GUI in real Chromium: click on the lesion to place the target, run / stop the
lesion path, the re-dock confirmation while motion is enabled. Leaves the shared workstation
released, disabled and un-latched for the other browser tests."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from viser import _messages as vm

from tests.support.browser import (
    click_button,
    holder_kept_alive,
    open_viser_page,
    send,
    side_target,
    take_control_and_enable,
)
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY, ray_hit_lesion


@pytest.fixture(scope="module")
def page(browser_context: Any, workstation: Any) -> Any:
    pg = open_viser_page(browser_context, workstation.control_url)
    svc = workstation.service
    with holder_kept_alive(svc):  # not the deadman's tests (test_gui_deadman.py)
        take_control_and_enable(pg, svc)
        yield pg
    holder = svc.holder
    if holder is not None:
        svc.disable(holder)
        svc.release_control(holder)
    pg.close()


def test_a_click_on_the_lesion_places_the_target_there(page: Any, workstation: Any) -> None:
    R, c = DEFAULT_ANATOMY.lesion_frame()
    origin = c - 0.2 * R[:, 2]  # outside, on the hole's side, looking along the hole axis
    direction = R[:, 2]
    hit = ray_hit_lesion(origin, direction)
    assert hit is not None
    msg = vm.SceneNodeClickMessage(
        name="/anatomy/lesion",
        instance_index=None,
        ray_origin=tuple(float(v) for v in origin),
        ray_direction=tuple(float(v) for v in direction),
        screen_pos=(0.5, 0.5),
        modifier=None,
    )
    send(page, msg)
    svc = workstation.service
    # the target is where the ray meets the lesion wall the loop uses (its mesh, not the ideal ellipsoid)
    wall = svc.lesion

    def on_wall_and_ray() -> bool:
        t = np.asarray(svc.snapshot().target_m)
        off_ray = np.linalg.norm(np.cross(t - origin, direction / np.linalg.norm(direction)))
        near = float(np.linalg.norm(t - hit)) < 1e-3 and float(off_ray) < 1e-9
        return near and abs(float(wall.signed_distance(t[None])[0])) < 1e-7

    wait_until(on_wall_and_ray, 20, "the target at the hit", page)
    assert svc.snapshot().mode in ("tracking", "idle", "hold")


def test_run_and_stop_the_lesion_path_from_the_panel(page: Any, workstation: Any) -> None:
    svc = workstation.service
    for attempt in range(3):
        click_button(page, "Run lesion path")
        wait_until(lambda: svc.snapshot().mode == "path" and svc.snapshot().path_id > 0, 20, "the path running", page)
        pid = svc.snapshot().path_id
        page.wait_for_timeout(500)
        click_button(page, "Stop path")
        wait_until(lambda p=pid: svc.path_outcome(p) is not None, 30, "the path stopped", page)
        outcome = svc.path_outcome(pid)
        assert outcome is not None
        if outcome[0] != "done" or attempt == 2:
            break
        # The seed path takes 16 s; a software-rendered page on a loaded machine delivered the
        # click later than that: the path ran to its end before the stop came. Once more.
        msg = f"the lesion path ended before the Stop click reached the server (try {attempt + 1})"
        warnings.warn(msg, stacklevel=1)
    assert outcome[0] == "stopped", outcome
    assert svc.snapshot().path_id == 0 and svc.snapshot().enabled


def test_redock_while_enabled_asks_first_and_cancel_keeps_moving(page: Any, workstation: Any) -> None:
    svc = workstation.service
    hole = svc.snapshot().hole_index
    click_button(page, "Re-dock")
    page.get_by_role("button", name="Cancel", exact=True).wait_for(timeout=20_000)  # the confirmation
    assert svc.snapshot().enabled, svc.snapshot().stop_reason  # nothing happened yet
    click_button(page, "Cancel")
    page.get_by_role("button", name="Cancel", exact=True).wait_for(state="hidden", timeout=20_000)
    snap = svc.snapshot()
    assert snap.enabled and snap.hole_index == hole, snap.stop_reason


def test_the_live_plot_draws_and_moves(page: Any, workstation: Any) -> None:
    import io

    from PIL import Image

    plot = page.locator(".uplot canvas").first
    plot.wait_for(timeout=20_000)
    plot.scroll_into_view_if_needed()
    first = plot.screenshot()
    gray = np.asarray(Image.open(io.BytesIO(first)).convert("L"), dtype=float)
    assert np.mean(np.abs(gray - np.median(gray)) > 30) > 0.005, "the plot looks empty"
    # move the tip (the plot's time axis is relative: a robot at rest draws the same picture)
    svc = workstation.service
    holder = svc.holder
    assert holder is not None
    snap = svc.snapshot()
    svc.set_target(holder, side_target(snap, 0.004))
    wait_until(lambda: plot.screenshot() != first, 20, "the plot to change", page)
    svc.set_target(holder, snap.model_tip_m)


def test_confirming_a_redock_disables_and_docks_into_the_chosen_hole(page: Any, workstation: Any) -> None:
    svc = workstation.service
    start = svc.snapshot().hole_index
    other = (start + 1) % len(svc.holes)
    assert svc.snapshot().enabled, svc.snapshot().stop_reason
    page.get_by_label("Screw hole").click()  # viser's dropdown (a Mantine select)
    page.get_by_role("option", name=svc.holes[other].name, exact=True).click()
    for attempt in (1, 2):
        seq = svc.snapshot().seq
        click_button(page, "Re-dock")
        try:
            click_button(page, "Disable and re-dock")
            break
        except Exception as exc:  # no confirmation asked: was motion still enabled at the click?
            stops = [x.stop_reason for x in svc.snapshots_since(seq) if not x.enabled]
            s = svc.snapshot()
            why = (
                f"no confirmation asked ({type(exc).__name__}); enabled {s.enabled}, stop_reason "
                f"{s.stop_reason!r}, first stop since the hole was chosen {stops[0] if stops else None!r}, "
                f"hole {s.hole_index}, fault {s.fault!r}"
            )
            if s.enabled or attempt == 2 or s.hole_index == other:
                raise AssertionError(why) from exc
            # Motion stopped before the click (not this test's subject, reported): enable, try again.
            warnings.warn(why, stacklevel=1)
            holder = svc.holder
            assert holder is not None
            svc.enable(holder)
            wait_until(lambda: svc.snapshot().enabled, 20, "motion enabled again", page)
    wait_until(lambda: not svc.snapshot().enabled, 20, "motion disabled", page)
    wait_until(lambda: svc.snapshot().hole_index == other, 60, "docked into the other hole", page)
    snap = svc.snapshot()
    hole = svc.holes[other]
    assert float(np.linalg.norm(np.cross(np.asarray(snap.rcm_m) - hole.point_m, hole.axis))) < 1e-6
    assert snap.rcm_distance_m < snap.eps_m  # the shaft passes through the new hole's RCM
    holder = svc.holder
    assert holder is not None
    svc.redock(holder, start)  # leave the shared workstation where the other tests expect it
    wait_until(lambda: svc.snapshot().hole_index == start, 60, "docked back", page)
