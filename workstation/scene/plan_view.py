"""The reach plan in the scene: the lesion's voxels coloured by whether the tip holds them from the
hole the robot is docked in (green held, red not), and the recommendation in the GUI.

``plan`` is ``studies.load_plan``'s dict (plain data: the scene sits below the studies). The view
follows re-docking: a thread reads the snapshot's hole a few times a second and recolours when
it changes; it only reads the service.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser
from numpy.typing import NDArray

from workstation.service import ControlPort

HELD_RGB = (40, 190, 80)
NOT_HELD_RGB = (220, 40, 40)
#: The colour of every voxel when the docked hole is not in the plan.
UNPLANNED_RGB = (150, 150, 150)


def plan_colors(reachable: Sequence[bool] | None, n: int) -> NDArray[np.uint8]:
    """RGB per voxel: ``HELD_RGB`` where held, ``NOT_HELD_RGB`` where not; all ``UNPLANNED_RGB`` when
    ``reachable`` is None (the hole is not in the plan). Shape (n, 3)."""
    if reachable is None:
        return np.tile(np.array(UNPLANNED_RGB, dtype=np.uint8), (n, 1))
    held = np.asarray(reachable, dtype=bool)[:, None]
    return np.where(held, np.array(HELD_RGB, dtype=np.uint8), np.array(NOT_HELD_RGB, dtype=np.uint8)).astype(np.uint8)


def plan_text(plan: dict[str, Any], docked_hole: str) -> str:
    """The GUI's words: the recommendation and what the docked hole reaches."""
    best = plan.get("best")
    lines = [f"**Reach plan** ({plan.get('study', '')})"]
    if best is None:
        lines.append("No case of the study finished.")
    else:
        lines.append(
            f"Recommended: **{best['hole']}** at {best['insertion_m'] * 1000:g} mm "
            f"({100 * best['coverage']:.0f} % of the lesion)"
        )
    here = plan["voxels"].get(docked_hole)
    if here is None:
        lines.append(f"Docked in {docked_hole}: not in the plan (voxels grey).")
    else:
        lines.append(
            f"Docked in {docked_hole}: {100 * here['coverage']:.0f} % held at {here['insertion_m'] * 1000:g} mm "
            "(voxels green held, red not)."
        )
    return "  \n".join(lines)


class PlanView:
    """The plan's voxels at ``/plan/voxels`` and its text in the GUI, for the docked hole."""

    def __init__(self, server: viser.ViserServer, service: ControlPort, plan: dict[str, Any], poll_s: float = 0.25):
        self.server = server
        self.service = service
        self.plan = plan
        self.poll_s = poll_s
        any_hole = next(iter(plan["voxels"].values()), None)
        self.points = np.asarray(any_hole["points_m"] if any_hole else np.zeros((0, 3)), dtype=np.float32)
        voxel = float(plan.get("voxel_m") or 0.002)
        self.cloud = server.scene.add_point_cloud(
            "/plan/voxels",
            self.points,
            plan_colors(None, len(self.points)),
            point_size=0.6 * voxel,
            point_shape="rounded",
        )
        self.text = server.gui.add_markdown("")
        self.shown: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.refresh()

    def docked_hole(self) -> str:
        return self.service.holes[self.service.snapshot().hole_index].name

    def refresh(self) -> None:
        """Colour the voxels and update the text for the docked hole (if it changed)."""
        hole = self.docked_hole()
        if hole == self.shown:
            return
        here = self.plan["voxels"].get(hole)
        self.cloud.colors = plan_colors(None if here is None else here["reachable"], len(self.points))
        self.text.content = plan_text(self.plan, hole)
        self.shown = hole

    def start(self) -> None:
        def loop() -> None:
            while not self._stop.wait(self.poll_s):
                self.refresh()

        self._thread = threading.Thread(target=loop, name="scene-plan", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
