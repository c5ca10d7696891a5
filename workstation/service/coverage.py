"""``CoverageTracker``: the lesion's coverage (``core.CoverageGrid``) fed from the published snapshots.

Off the loop: a thread of the process that owns the scene and the API reads every period's true tip
(``Snapshot.tip_m``) with ``snapshots_since`` (or the ring's ``columns_since``) at ``COVERAGE_HZ``
and sweeps the path since its last read, so no period is lost and the loop never waits. The tip's
path is swept as segments between consecutive periods; a segment longer than ``JUMP_M`` (a re-dock
moves the arm in one period) is left out. Coverage restarts (``reset``) when the tool is docked in
another hole, after a re-dock (``reset(after_seq=…)`` from the re-dock's callers), when the
service's lesion is another one, or on the holder's request.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from workstation.core import COVERAGE_RADIUS_M, COVERAGE_VOXEL_M, CoverageGrid
from workstation.service.port import ControlPort

#: The tracker's rate [Hz]: the tip path of ~12 periods (at 125 Hz) per sweep.
COVERAGE_HZ = 10.0
#: A tip step longer than this between two swept periods is a jump, not swept [m].
JUMP_M = 0.005


class CoverageTracker:
    """What the tool has swept of the service's lesion, kept current from its snapshots.

    Args:
        service: the control port (``snapshots_since``, ``lesion``).
        voxel_m, radius_m: the grid's voxel edge and the swept radius [m] (``core.coverage``).
        hz: how often the thread sweeps.
    """

    def __init__(
        self,
        service: ControlPort,
        voxel_m: float = COVERAGE_VOXEL_M,
        radius_m: float = COVERAGE_RADIUS_M,
        hz: float = COVERAGE_HZ,
    ) -> None:
        self.service = service
        self.hz = float(hz)
        self._voxel_m, self._radius_m = voxel_m, radius_m
        self._lock = threading.Lock()
        self._surface = service.lesion
        self.grid = CoverageGrid(self._surface, voxel_m, radius_m)
        snap = service.snapshot()
        self._seq = snap.seq  # the last period read
        self._hole = snap.hole_index
        self._last_tip: np.ndarray | None = None
        self._ignore_until = -1
        #: Periods the ring dropped before they were read (a reader too slow; gaps are bridged).
        self.lost = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the thread ------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="coverage", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(1.0 / self.hz):
            self.poll()

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(seq (N,), tip_m (N, 3), hole_index (N,))`` of every period since the last read."""
        columns = getattr(self.service, "columns_since", None)
        if columns is not None:
            c = columns(self._seq, ("tip_m", "hole_index"))
            return c["seq"], np.asarray(c["tip_m"], dtype=float).reshape(-1, 3), c["hole_index"]
        snaps = self.service.snapshots_since(self._seq)
        seq = np.array([s.seq for s in snaps], dtype=np.int64)
        tips = np.array([s.tip_m for s in snaps], dtype=float).reshape(-1, 3)
        return seq, tips, np.array([s.hole_index for s in snaps], dtype=np.int64)

    def poll(self) -> int:
        """Sweep the tip's path since the last call; returns the count of newly covered voxels."""
        seq, tips, holes = self._read()
        if len(seq) == 0:
            return 0
        with self._lock:
            if self.service.lesion is not self._surface:  # another lesion: a new grid
                self._surface = self.service.lesion
                self.grid = CoverageGrid(self._surface, self._voxel_m, self._radius_m)
                self._last_tip = None
            self.lost += int(seq[0] - self._seq - 1) if self._seq > 0 else 0
            self._seq = int(seq[-1])
            keep = seq > self._ignore_until
            seq, tips, holes = seq[keep], tips[keep], holes[keep]
            new = 0
            # Split where the hole changes: coverage restarts in the new hole.
            cuts = np.nonzero(np.diff(np.concatenate([[self._hole], holes])))[0]
            for part, (tp, hl) in enumerate(zip(np.split(tips, cuts), np.split(holes, cuts), strict=True)):
                if len(tp) == 0:
                    continue
                if part > 0 or hl[0] != self._hole:
                    self.grid.reset()
                    self._last_tip = None
                    self._hole = int(hl[0])
                path = tp if self._last_tip is None else np.vstack([self._last_tip, tp])
                new += self.grid.sweep(path, max_step_m=JUMP_M)
                self._last_tip = tp[-1].copy()
            return new

    # -- requests and reads ----------------------------------------------------------------------
    def reset(self, after_seq: int | None = None) -> None:
        """Nothing covered; with ``after_seq`` the periods up to that one are not swept either (a
        re-dock: the loop applies it at its next period, the one in progress is still the old pose)."""
        with self._lock:
            self.grid.reset()
            self._last_tip = None
            if after_seq is not None:
                self._ignore_until = max(self._ignore_until, int(after_seq))

    @property
    def fraction(self) -> float:
        """The covered share of the lesion's voxels, 0..1."""
        return self.grid.fraction

    @property
    def version(self) -> int:
        """Changes whenever the covered set changed (``CoverageGrid.version``)."""
        return self.grid.version

    def status(self, mask: bool = False, points: bool = False) -> dict[str, Any]:
        """The coverage as plain data: ``fraction``, ``voxel_m``, ``radius_m``, ``n_voxels``,
        ``n_covered``, ``shape``, ``origin_m``, ``seq`` (the last period swept), ``hole_index``,
        ``version``; with ``mask`` the packed covered and inside masks (``CoverageGrid.packed``);
        with ``points`` the covered voxels' centres [m] (N, 3)."""
        with self._lock:
            g = self.grid
            out: dict[str, Any] = {
                "fraction": g.fraction,
                "voxel_m": g.voxel_m,
                "radius_m": g.radius_m,
                "n_voxels": g.n_inside,
                "n_covered": g.n_covered,
                "shape": list(g.shape),
                "origin_m": [float(v) for v in g.origin_m],
                "seq": self._seq,
                "hole_index": self._hole,
                "version": g.version,
                "lost_periods": self.lost,
            }
            if mask:
                out["covered_mask"] = g.packed()
                out["inside_mask"] = g.packed(g.inside)
            if points:
                out["covered_m"] = g.centres_m(g.covered)
            return out

    def covered_points(self) -> tuple[int, np.ndarray]:
        """``(version, centres (N, 3) [m])`` of the covered voxels, read together."""
        with self._lock:
            return self.grid.version, self.grid.centres_m(self.grid.covered)
