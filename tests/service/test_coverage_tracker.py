"""``CoverageTracker`` on a running loop: it sweeps every period's tip (none lost) and restarts when
the tool is docked in another hole (the re-dock's jump is never swept)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from tests.support.browser import holder_kept_alive
from tests.support.wait import wait_until
from workstation.core import CoverageGrid
from workstation.service import ControlService, CoverageTracker

ME = "tracker-test"


@pytest.fixture
def svc() -> Iterator[ControlService]:
    s = ControlService(rate_hz=125.0)
    s.start()
    yield s
    s.stop()


def test_every_period_is_swept_and_another_hole_restarts_it(svc: ControlService) -> None:
    tracker = CoverageTracker(svc)  # polled by hand here: the thread does the same at 10 Hz
    svc.take_control(ME)
    snap = svc.snapshot()
    tip, n = np.asarray(snap.tip_m), -np.asarray(snap.entry_axis)  # the docked tip is beyond the lesion
    tips: list[np.ndarray] = []
    svc.add_listener(lambda s: tips.append(np.asarray(s.tip_m)))
    with holder_kept_alive(svc):
        svc.enable(ME)
        pid = svc.run_path(ME, [tip.tolist(), (tip + 0.012 * n).tolist()], speed_m_s=0.01)
        while svc.path_outcome(pid) is None:
            tracker.poll()
            time.sleep(0.1)
        svc.disable(ME)
    time.sleep(0.1)
    tracker.poll()
    assert tracker.lost == 0
    # The same as sweeping every period's tip at once (the listener saw them all).
    ref = CoverageGrid(svc.lesion)
    ref.sweep(np.array(tips))
    assert tracker.grid.n_covered == ref.n_covered > 50
    assert np.array_equal(tracker.grid.covered, ref.covered)
    # Another hole: the tip leaves the lesion in one period; coverage restarts, the jump is not swept.
    svc.redock(ME, 1)
    wait_until(lambda: svc.snapshot().hole_index == 1, 30.0, "docked in hole 1")
    time.sleep(0.1)
    tracker.poll()
    status = tracker.status()
    assert status["hole_index"] == 1 and status["n_covered"] == 0, status
