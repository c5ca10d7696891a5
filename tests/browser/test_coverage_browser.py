"""The coverage display in real Chromium: while a path runs into the lesion the page's readout shows
the swept share growing and the scene's ``/anatomy/coverage`` cloud gains voxels. Leaves the shared
workstation released and disabled."""

from __future__ import annotations

import re
import time
from typing import Any

import numpy as np

from tests.support.browser import holder_kept_alive, open_viser_page, take_control_and_enable
from tests.support.wait import wait_until

SHARE = re.compile(r"([\d.]+) % of the lesion \((\d+) / (\d+) voxels")


def _shown(page: Any) -> tuple[float, int]:
    """The page's coverage row: (share [%], covered voxels)."""
    text = page.locator("td", has_text="of the lesion (").first.inner_text(timeout=20_000)
    m = SHARE.search(text)
    assert m is not None, text
    return float(m.group(1)), int(m.group(2))


def test_the_coverage_display_grows_while_a_path_runs(browser_context: Any, workstation: Any) -> None:
    svc = workstation.service
    page = open_viser_page(browser_context, workstation.control_url)
    try:
        with holder_kept_alive(svc):
            holder = take_control_and_enable(page, svc)
            workstation.coverage.reset(after_seq=svc.snapshot().seq)
            wait_until(lambda: _shown(page)[1] == 0, 30, "the readout at 0 voxels after the reset", page)
            snap = svc.snapshot()
            tip, back = np.asarray(snap.tip_m), -np.asarray(snap.entry_axis)  # the docked tip is beyond the lesion
            pid = svc.run_path(holder, [tip.tolist(), (tip + 0.012 * back).tolist()], speed_m_s=0.004)
            seen = [_shown(page)]
            t_end = time.monotonic() + 60.0
            while time.monotonic() < t_end:
                seen.append(_shown(page))
                if svc.path_outcome(pid) is not None and seen[-1][1] == workstation.coverage.grid.n_covered:
                    break
                time.sleep(0.3)
            shares = [s for s, _ in seen]
            counts = [n for _, n in seen]
            assert counts[-1] > counts[0] and np.all(np.diff(counts) >= 0), seen  # grew, never shrank
            assert len(set(counts)) >= 3, seen  # in steps while the path ran, not only at its end
            assert shares[-1] > 0.5, seen  # 6.5 mm of a 2 mm radius path in a 12 cm³ lesion: ~0.6 %
            # the scene's cloud shows every covered voxel (redrawn at ≤ 2 Hz)
            wait_until(
                lambda: workstation.viewer.coverage_view.count == workstation.coverage.grid.n_covered,
                10,
                "the scene's coverage cloud up to date",
                page,
            )
            assert workstation.viewer.coverage_view.count == counts[-1]
    finally:
        holder = svc.holder
        if holder is not None:
            svc.disable(holder)
            svc.release_control(holder)
        page.close()
