"""The lesion's coverage in the scene: the swept voxels at ``/anatomy/coverage`` and the readout's row.

One point cloud (a point per covered voxel centre, placed at the grid's origin so float16 offsets
keep 0.03 mm), redrawn at most ``COVERAGE_SCENE_HZ`` and only when the covered set changed
(``CoverageTracker.version``): cheap in software-rendered Chromium, one node whatever the count.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import viser

from workstation.service import CoverageTracker

#: Most redraws of the covered voxels per second.
COVERAGE_SCENE_HZ = 2.0
#: The covered voxels' colour (teal: apart from the lesion's pink/amber/red and the plan's green/red).
COVERED_RGB = (20, 190, 200)


def coverage_readout(tracker: CoverageTracker) -> str:
    """The readout's row (a table's cells): the swept share and the voxel counts."""
    g = tracker.grid
    return (
        f"coverage | **{g.fraction * 100:.1f} %** of the lesion ({g.n_covered} / {g.n_inside} voxels of "
        f"{g.voxel_m * 1e3:g} mm, tool radius {g.radius_m * 1e3:g} mm)"
    )


class CoverageView:
    """The covered voxels drawn from ``tracker`` on ``server``'s scene (``update`` from the scene thread)."""

    def __init__(self, server: viser.ViserServer, tracker: CoverageTracker) -> None:
        self.server = server
        self.tracker = tracker
        self.shown_version = -1
        #: How many voxels the node shows now.
        self.count = 0
        self._next_s = 0.0
        self._node: Any = None

    def update(self, now_s: float | None = None) -> bool:
        """Redraw if the covered set changed and the last redraw is ``1 / COVERAGE_SCENE_HZ`` old;
        returns whether it redrew."""
        now = time.monotonic() if now_s is None else now_s
        if now < self._next_s or self.tracker.version == self.shown_version:
            return False
        version, points = self.tracker.covered_points()
        origin = self.tracker.grid.origin_m
        empty = len(points) == 0
        local = np.zeros((1, 3), np.float32) if empty else (points - origin).astype(np.float32)
        self._node = self.server.scene.add_point_cloud(
            "/anatomy/coverage",
            local,
            COVERED_RGB,
            point_size=0.8 * self.tracker.grid.voxel_m,
            point_shape="square",
            position=np.asarray(origin, dtype=float),
            visible=not empty,
        )
        self.shown_version, self.count = version, len(points)
        self._next_s = now + 1.0 / COVERAGE_SCENE_HZ
        return True
