"""``workstation simulate … --record``: the simulated run as ``telemetry.mcap`` (+ ``scene.viser``).

The headless simulation (``workstation.headless.simulate.run``) returns its ``frames.csv``
columns; each frame ``k`` becomes a ``Snapshot`` (``seq = k``, ``t_s = k / rate_hz``) as the
control service would publish it while running the scenario's path: mode ``path``, the
reference and the measured (plant) tip, the solver's status and times, the RCM distance;
``path_progress`` is 0 during the approach and the arc length done along the path over its
length during tracking (at least the smallest positive float, so the phase reads back as
``track``). These go through the same ``TelemetryWriter`` as a live recording, so
``export --csv`` of the MCAP gives back ``frames.csv`` (a test checks it byte for byte).

The scene: an off-screen ``viser.ViserServer`` (loopback, free port, no client needed) with the
workstation's own ``SceneViewer`` built on these snapshots, one frame every ``1 / scene_hz``
of simulated time, recorded with viser's serializer.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from workstation.core import COVERAGE_COLUMN, DEFAULT_ANATOMY, Anatomy, ClosedSurface, Snapshot
from workstation.headless.scenario import Scenario
from workstation.kinematics import RobotModel, load_default
from workstation.recording import MCAP_NAME, VISER_NAME, TelemetryWriter, load_coverage_grid

#: Holder recorded in the simulated snapshots.
SIM_HOLDER = "simulate"


def _ro(a: Any) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


def hole_of_entry(point_m: Any, anatomy: Anatomy = DEFAULT_ANATOMY) -> int:
    """Index of the anatomy's screw hole nearest to an entry point (the scenario's entry)."""
    holes = anatomy.holes()
    d = [float(np.linalg.norm(np.asarray(h.point_m) - np.asarray(point_m))) for h in holes]
    return int(np.argmin(d))


def snapshots_from_frames(scenario: Scenario, data: dict[str, np.ndarray]) -> list[Snapshot]:
    """The simulation's frames as the control service's snapshots (module docstring)."""
    settings = scenario.controller_settings()
    dt = 1.0 / scenario.rate_hz
    r = _ro(scenario.entry.point_m)
    axis = np.asarray(scenario.entry.axis, dtype=float)
    axis = _ro(axis / np.linalg.norm(axis))
    path = scenario.path_array()
    pts = np.vstack([path, path[:1]]) if scenario.closed else path
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    hole = hole_of_entry(r)
    fixtures = ",".join(scenario.fixture_spec().names())
    n = len(data["t_s"])
    out: list[Snapshot] = []
    held = 0
    s_m = 0.0
    prev_ref: np.ndarray | None = None
    for k in range(n):
        q = np.array([data[c][k] for c in ("q1", "q2", "q3", "q4", "q5", "q6", "q_sdm_m")], dtype=float)
        ref = np.array([data[f"target_{a}_m"][k] for a in "xyz"], dtype=float)
        phase = str(data["phase"][k])
        if phase == "track":
            s_m += float(np.linalg.norm(ref - path[0])) if prev_ref is None else float(np.linalg.norm(ref - prev_ref))
            prev_ref = ref
            progress = max(min(s_m / length, 1.0), sys.float_info.min) if length > 0 else 1.0
            target = ref
        else:
            progress = 0.0
            target = path[0]
        status = str(data["status"][k])
        held += status != "solved"
        out.append(
            Snapshot(
                seq=k,
                t_s=float(data["t_s"][k]),
                q=_ro(q),
                tip_m=_ro([data[f"tip_{a}_m"][k] for a in "xyz"]),
                model_tip_m=_ro([data[f"model_tip_{a}_m"][k] for a in "xyz"]),
                target_m=_ro(target),
                reference_m=_ro(ref),
                tip_error_m=float(data["tip_error_m"][k]),
                rcm_m=r,
                entry_axis=axis,
                rcm_distance_m=float(data["rcm_dist_m"][k]),
                eps_m=settings.eps_m,
                cable_m=float(q[6]),
                status=status,
                message="",
                solve_us=float(data["solve_us"][k]),
                step_us=float(data["step_us"][k]),
                period_s=dt,
                period_mean_s=dt,
                period_max_s=dt,
                rate_hz=scenario.rate_hz,
                mode="path",
                enabled=True,
                estop=False,
                holder=SIM_HOLDER,
                hole_index=hole,
                path_progress=progress,
                tip_speed_m_s=settings.tip_speed_max_m_s,
                held_steps=held,
                path_id=1,
                tip_outside_lesion_m=float(data["tip_outside_lesion_m"][k]),
                fixtures=fixtures,
            )
        )
    return out


def write_telemetry(
    scenario: Scenario,
    snaps: list[Snapshot],
    out: Path,
    progress: Callable[[str], None] | None = None,
    coverage: np.ndarray | None = None,
    grid: dict[str, Any] | None = None,
) -> Path:
    """Write the snapshots (and the scenario's path) to ``out / telemetry.mcap``; with ``coverage`` (the
    ``frames.csv`` column) and its ``grid`` (``recording.load_coverage_grid``) also ``/coverage`` at every
    frame where it changed, the masks at the end (so the export equals ``frames.csv``)."""
    path = out / MCAP_NAME
    meta = {
        "source": "simulate",
        "scenario": scenario.name,
        "rate_hz": str(scenario.rate_hz),
        "speed_m_s": str(scenario.speed_m_s),
        "eps_m": str(scenario.controller_settings().eps_m),
    }
    w = TelemetryWriter(path, epoch_ns=time.time_ns(), metadata=meta)
    try:
        w.write_path(0.0, 1, scenario.path_array().tolist(), scenario.speed_m_s, scenario.closed)
        cov = _coverage_messages(snaps, coverage, grid) if coverage is not None and grid is not None else {}
        for i, s in enumerate(snaps):
            w.write(s)
            if i in cov:
                w.write_coverage(s.t_s, cov[i])
            w.maybe_flush()
            if progress is not None and i % 5000 == 4999:
                progress(f"telemetry: {i + 1}/{len(snaps)} frames")
    finally:
        w.close()
    return path


def _coverage_messages(snaps: list[Snapshot], coverage: np.ndarray, grid: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """``CoverageTracker.status``-like dicts of the frames where the coverage changed (and the first and
    last, the last with the masks), by frame index."""
    inside, covered = np.asarray(grid["inside"], dtype=bool), np.asarray(grid["covered"], dtype=bool)
    n_voxels = int(inside.sum())
    cov = np.asarray(coverage, dtype=float)
    change = np.flatnonzero(np.concatenate([[True], cov[1:] != cov[:-1]]))
    out: dict[int, dict[str, Any]] = {}
    for k in sorted({*change.tolist(), len(cov) - 1}):
        out[k] = {
            "seq": snaps[k].seq,
            "fraction": float(cov[k]),
            "n_covered": int(round(float(cov[k]) * n_voxels)),
            "n_voxels": n_voxels,
            "voxel_m": float(grid["voxel_m"]),
            "radius_m": float(grid["radius_m"]),
            "hole_index": snaps[k].hole_index,
            "shape": [int(v) for v in inside.shape],
            "origin_m": [float(v) for v in grid["origin_m"]],
        }
    last = out[len(cov) - 1]
    last["covered_mask"], last["inside_mask"] = (
        np.packbits(covered.ravel()).tobytes(),
        np.packbits(inside.ravel()).tobytes(),
    )
    return out


class _ReplaySource:
    """What ``SceneViewer`` reads from a service, for snapshots that are replayed, not computed."""

    def __init__(
        self, first: Snapshot, anatomy: Anatomy, lesion: ClosedSurface | None = None, fixtures: Any = None
    ) -> None:
        from workstation.control import ControllerSettings, FixtureSpec

        self.anatomy = anatomy
        self.lesion = lesion
        self.fixtures = FixtureSpec() if fixtures is None else fixtures  # the run's (planes are drawn)
        self.holes = anatomy.holes()
        self.model = RobotModel(load_default())
        self.settings = ControllerSettings()
        self.holder: str | None = None
        self._snap = first

    def snapshot(self) -> Snapshot:
        return self._snap

    def client_disconnected(self, client_id: str) -> None:
        return None


def record_scene(
    scenario: Scenario,
    snaps: list[Snapshot],
    out_path: Path,
    scene_hz: float = 30.0,
    progress: Callable[[str], None] | None = None,
) -> int:
    """Render the snapshots in the workstation's scene at ``scene_hz`` (simulated time) into a
    ``.viser`` file; returns its size [bytes]."""
    import viser

    from workstation.scene import SceneViewer
    from workstation.service import ControlPort

    server = viser.ViserServer(host="127.0.0.1", port=0, label="SDM replay", verbose=False)
    try:
        src = _ReplaySource(snaps[0], DEFAULT_ANATOMY, scenario.lesion_surface(), scenario.fixture_spec())
        viewer = SceneViewer(server, cast(ControlPort, src), lesion_path=scenario.lesion_path())
        ser = server.get_scene_serializer()
        frame_s = 1.0 / scene_hz
        t_next = snaps[0].t_s
        n_frames = 0
        for s in snaps:
            if s.t_s + 1e-9 < t_next:
                continue
            viewer.render_frame(s)
            ser.insert_sleep(frame_s)
            t_next += frame_s
            n_frames += 1
            if progress is not None and n_frames % 300 == 0:
                progress(f"scene: {s.t_s:.1f} / {snaps[-1].t_s:.1f} s")
        data = ser.serialize()
    finally:
        server.stop()
    out_path.write_bytes(data)
    return len(data)


def record_simulation(
    scenario: Scenario,
    data: dict[str, np.ndarray],
    out: str | Path,
    scene: bool = True,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Write ``telemetry.mcap`` (and ``scene.viser`` if ``scene``) into ``out``; returns sizes [bytes]."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    snaps = snapshots_from_frames(scenario, data)
    coverage = data.get(COVERAGE_COLUMN)
    grid = load_coverage_grid(out) if coverage is not None else None
    mcap_path = write_telemetry(scenario, snaps, out, progress, coverage, grid)
    result: dict[str, Any] = {"mcap": str(mcap_path), "mcap_bytes": mcap_path.stat().st_size}
    if scene:
        vpath = out / VISER_NAME
        result["viser"] = str(vpath)
        result["viser_bytes"] = record_scene(scenario, snaps, vpath, progress=progress)
    return result
