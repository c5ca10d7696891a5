"""The browser deadman in real Chromium. The holder's page beats every 100 ms (a worker of its
access script, on /sdm/heartbeat) while its main thread lives; the loop disables motion 0.5 s
after the last beat: a hidden page stops beating at once, a frozen one (no tasks, no timers) can't,
a hung one (main thread busy) stops once it was silent for ``MAIN_STALL_S``. The holder keeps the
lease and may enable again."""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.support.browser import open_viser_page, side_target, take_control_and_enable
from tests.support.wait import wait_until
from workstation.service.lease import DEADMAN_S

#: The access script's MAIN_STALL_MS [s] (web_static/scene_access.js).
MAIN_STALL_S = 5.0


@pytest.fixture
def holder_page(browser_context: Any, workstation: Any) -> Any:
    page = open_viser_page(browser_context, workstation.control_url)
    svc = workstation.service
    take_control_and_enable(page, svc)
    svc.set_target(str(svc.holder), side_target(svc.snapshot(), 0.003))
    yield page
    page.close()
    wait_until(lambda: svc.holder is None, 20, "the lease released on close")


#: Makes the page's document report ``visibilityState`` = the argument and fire ``visibilitychange``;
#: returns when the page did it (the page's clock is this machine's) [s].
_SET_VISIBILITY = (
    "v => { Object.defineProperty(document, 'visibilityState', {value: v, configurable: true});"
    " document.dispatchEvent(new Event('visibilitychange')); return Date.now() / 1000; }"
)


def _trip(svc: Any, since_seq: int, timeout_s: float = 6.0) -> Any:
    """The first snapshot after ``since_seq`` with motion disabled."""
    wait_until(lambda: not svc.snapshot().enabled, timeout_s, "motion disabled")
    return next(s for s in svc.snapshots_since(since_seq) if not s.enabled)


def _check_trip(trip: Any, holder: str) -> None:
    """Disabled by the deadman, 0.5 s (+ at most two periods) after the last heartbeat; lease kept."""
    assert trip.stop_reason.startswith("deadman:") and trip.holder == holder, trip.stop_reason
    assert DEADMAN_S < trip.heartbeat_age_s <= DEADMAN_S + 2.0 / trip.rate_hz


def test_the_holders_page_keeps_motion_enabled(holder_page: Any, workstation: Any) -> None:
    svc = workstation.service
    seq = svc.snapshot().seq
    time.sleep(3.0)
    seen = svc.snapshots_since(seq)
    assert all(s.enabled for s in seen), "the page's heartbeats did not keep motion enabled"
    print(f"\nholder page: heartbeat age max {max(s.heartbeat_age_s for s in seen) * 1e3:.0f} ms over 3 s")


def test_a_hidden_holder_page_stops_motion_half_a_second_later_and_may_enable_again(
    holder_page: Any, workstation: Any
) -> None:
    svc = workstation.service
    holder = str(svc.holder)
    seq = svc.snapshot().seq
    t_hide = holder_page.evaluate(_SET_VISIBILITY, "hidden")
    trip = _trip(svc, seq)
    _check_trip(trip, holder)
    after = trip.wall_s - t_hide
    print(f"\nhidden page: motion disabled {after * 1e3:.0f} ms after it was hidden")
    assert after <= DEADMAN_S + 0.4  # the beat before the hiding came at most one interval (+ slack) earlier
    holder_page.evaluate(_SET_VISIBILITY, "visible")
    assert svc.holder == holder  # the lease outlives the deadman
    holder_page.get_by_text("Motion stopped").first.wait_for(timeout=20_000)  # told why
    box = holder_page.get_by_role("checkbox").first
    wait_until(lambda: not box.is_checked(), 20, "the checkbox showing motion disabled", holder_page)
    box.click()  # enabling again is the holder's choice
    wait_until(lambda: svc.snapshot().enabled, 20, "motion enabled again", holder_page, state=svc.snapshot)
    seq = svc.snapshot().seq
    time.sleep(1.0)
    assert all(s.enabled for s in svc.snapshots_since(seq)), "the page's beats did not keep motion enabled again"


def test_a_frozen_holder_tab_stops_motion_half_a_second_after_its_last_beat(holder_page: Any, workstation: Any) -> None:
    svc = workstation.service
    holder = str(svc.holder)
    cdp = holder_page.context.new_cdp_session(holder_page)
    seq = svc.snapshot().seq
    # A frozen tab runs no timer and no task, its workers' neither: the paused virtual time stops
    # every timer (the workers' too), Chromium's lifecycle freeze the page's tasks.
    t_asked = time.time()
    cdp.send("Emulation.setVirtualTimePolicy", {"policy": "pause"})
    t_frozen = time.time()  # the timers stopped between t_asked and now
    cdp.send("Page.setWebLifecycleState", {"state": "frozen"})
    trip = _trip(svc, seq)
    _check_trip(trip, holder)
    after = trip.wall_s - t_frozen
    print(
        f"\nfrozen tab: motion disabled {after * 1e3:.0f} ms after its timers stopped "
        f"(the freeze took {(t_frozen - t_asked) * 1e3:.0f} ms to ask)"
    )
    assert after <= DEADMAN_S + 0.3
    assert svc.holder == holder


def test_a_hung_page_stops_motion_too(holder_page: Any, workstation: Any) -> None:
    svc = workstation.service
    seq = svc.snapshot().seq
    hang_s = MAIN_STALL_S + DEADMAN_S + 1.5
    t0 = holder_page.evaluate(
        "s => { const t0 = Date.now(); while (Date.now() - t0 < 1000 * s) {} return t0 / 1000; }", hang_s
    )
    trips = [s for s in svc.snapshots_since(seq) if not s.enabled]
    assert trips, f"motion stayed enabled while the page hung for {hang_s:g} s"
    _check_trip(trips[0], str(svc.holder))
    print(f"\nhung page: motion disabled {(trips[0].wall_s - t0) * 1e3:.0f} ms after its main thread hung")
    assert trips[0].wall_s - t0 <= MAIN_STALL_S + DEADMAN_S + 0.4
