"""The tool's reachable workspace for the loop's current entry: the one check every target source
(REST, the browser's gizmo and lesion clicks) applies before posting a target.

``Reach`` caches one ``control.ToolWorkspace`` per (screw hole, entry cone) of a ``ControlPort``.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from workstation.control import ToolWorkspace
from workstation.core import FloatArray
from workstation.service.port import ControlPort


class Reach:
    """Reachability of tip targets [m] (world) from the service's current entry."""

    def __init__(self, service: ControlPort) -> None:
        self.service = service
        self._cache: dict[tuple[int, float], ToolWorkspace] = {}
        self._lock = threading.Lock()

    def workspace(self) -> ToolWorkspace:
        """The ``ToolWorkspace`` of the current screw hole and entry cone (built once per pair)."""
        svc = self.service
        key = (svc.snapshot().hole_index, svc.settings.entry_cone_deg)
        with self._lock:
            ws = self._cache.get(key)
            if ws is None:
                hole = svc.holes[key[0]]
                ws = ToolWorkspace(
                    svc.model.snake,
                    svc.model.tool,
                    np.asarray(hole.point_m),
                    np.asarray(hole.axis),
                    math.radians(key[1]),
                )
                self._cache[key] = ws
        return ws

    def why_unreachable(self, target_m: FloatArray) -> str | None:
        """None if the tool can put its tip at ``target_m`` [m], world; else why not."""
        return self.workspace().why_unreachable(np.asarray(target_m, dtype=float))
