"""Reach planning's pieces without Ray: the voxel grid, the per-voxel checks, chunking, ranking."""

from __future__ import annotations

import dataclasses

import numpy as np

from workstation.core import DEFAULT_ANATOMY
from workstation.kinematics import load_default
from workstation.studies import cases, parse_study, reach


def _ctx(**reach_patch: object) -> reach.ReachContext:
    study = parse_study({"kind": "reach", "reach": {"insertion_m": [0.04], "voxel_m": 0.006, **reach_patch}})
    return cases.reach_context(study, load_default())


def _entry(hole: int = 0, depth: float = 0.04) -> reach.Entry:
    h = DEFAULT_ANATOMY.holes()[hole]
    return reach.dock_entry(load_default(), h.name, h.point_m, h.axis, depth)


def test_voxels_fill_the_lesion_in_a_serpentine_order() -> None:
    R, c = DEFAULT_ANATOMY.lesion_frame()
    axes = np.asarray(DEFAULT_ANATOMY.lesion_semi_axes_m)
    for h in (0.003, 0.002):
        v = reach.lesion_voxels(DEFAULT_ANATOMY, h)
        assert np.all(np.sum((((v - c) @ R) / axes) ** 2, axis=1) <= 1.0)
        # The grid's count is the lesion's volume in voxels (to a few per cent at these sizes).
        assert abs(len(v) * h**3 / DEFAULT_ANATOMY.lesion_volume_m3 - 1.0) < 0.05
        assert len(np.unique(np.round(v / h, 6), axis=0)) == len(v)
        # Mostly neighbours: consecutive centers a voxel apart, except where a row meets the wall.
        step = np.linalg.norm(np.diff(v, axis=0), axis=1)
        assert np.mean(step < 1.01 * h) > 0.8


def test_a_voxel_beyond_the_tools_reach_is_refused_by_the_workspace_check() -> None:
    ctx = _ctx()
    entry = _entry()
    far = np.asarray(entry.point_m) + 0.2 * np.asarray(entry.axis)  # 200 mm deep: beyond the 121 mm reach
    near = np.asarray(entry.point_m) + 0.06 * np.asarray(entry.axis)
    ctx = dataclasses.replace(ctx, voxels_m=np.array([near, far]))
    out = reach.check_chunk(ctx, entry, 0, 2)
    assert out["reachable"] == [True, False]
    assert out["refused_by"] == ["", "workspace"]
    assert "beyond the tool's reach" in out["why"][1]
    assert 0.0 <= out["tilt_deg"][0] <= ctx.settings.entry_cone_deg and np.isnan(out["tilt_deg"][1])


def test_a_voxel_the_controller_cannot_hold_is_not_counted() -> None:
    """The dry run decides what the workspace check lets through: with a lag limit no step can
    meet, every voxel is refused by it (and none counted as held)."""
    ctx = _ctx(lag_limit_m=1e-9)
    entry = _entry()
    out = reach.check_chunk(ctx, entry, 0, 3)
    assert out["reachable"] == [False, False, False]
    assert set(out["refused_by"]) == {"dry_run"}
    assert all(w.startswith("lags ") for w in out["why"])


def test_the_entry_cone_limits_what_another_hole_reaches() -> None:
    """The lesion lies behind hole_1: a 20° cone still holds all of it from there, not from hole_2
    (its voxels are 19–49° off that hole's axis)."""
    ctx = _ctx(controller={"entry_cone_deg": 20})
    n = len(ctx.voxels_m)
    own = reach.check_chunk(ctx, _entry(0), 0, n)
    other = reach.check_chunk(ctx, _entry(1), 0, n)
    assert all(own["reachable"])
    assert 0 < sum(other["reachable"]) < n
    assert set(r for r, ok in zip(other["refused_by"], other["reachable"], strict=True) if not ok) == {"workspace"}


def test_chunks_give_the_same_verdicts_whatever_runs_them() -> None:
    """A chunk's result depends on the case and the chunk only: run twice (as two workers would),
    the same verdicts, and every voxel a chunk holds is held from the docked pose too."""
    ctx = _ctx()
    entry = _entry()
    a = reach.check_chunk(ctx, entry, 0, 6)
    b = reach.check_chunk(ctx, entry, 0, 6)
    assert a["reachable"] == b["reachable"] and a["why"] == b["why"]
    singles = [reach.check_chunk(ctx, entry, i, i + 1)["reachable"][0] for i in range(6)]
    assert singles == a["reachable"]


def test_ranking_prefers_coverage_then_less_tilt() -> None:
    rows = [
        {"case_id": "a", "index": 0, "status": "ok", "coverage": 0.9, "tilt_mean_deg": 5.0},
        {"case_id": "b", "index": 1, "status": "ok", "coverage": 1.0, "tilt_mean_deg": 15.0},
        {"case_id": "c", "index": 2, "status": "ok", "coverage": 1.0, "tilt_mean_deg": 12.0},
        {"case_id": "d", "index": 3, "status": "undockable", "coverage": 0.0, "tilt_mean_deg": None},
        {"case_id": "e", "index": 4, "status": "ok", "coverage": 0.0, "tilt_mean_deg": None},
    ]
    assert [r["case_id"] for r in reach.rank_cases(rows)] == ["c", "b", "a", "e"]


def test_case_ids_follow_their_inputs() -> None:
    study = parse_study({"kind": "reach", "reach": {"holes": ["hole_1"], "insertion_m": [0.04], "voxel_m": 0.006}})
    ctx = cases.reach_context(study, load_default())
    one = cases.reach_cases(study, ctx)[0].case_id
    assert cases.reach_cases(study, ctx)[0].case_id == one
    slower = parse_study(
        {"kind": "reach", "reach": {"holes": ["hole_1"], "insertion_m": [0.04], "voxel_m": 0.006, "speed_m_s": 0.004}}
    )
    assert cases.reach_cases(slower, cases.reach_context(slower, load_default()))[0].case_id != one


def test_a_hole_that_cannot_be_docked_is_a_finished_case_with_the_reason() -> None:
    """A cup 1.2 m from the UR5's base (beyond its reach): every case is decided on the driver,
    ``undockable`` with the docking error, no task to run, and no voxel counted as held."""
    far = dataclasses.replace(DEFAULT_ANATOMY, cup_center_m=(1.2, 0.1, 0.12))
    study = parse_study({"kind": "reach", "reach": {"holes": ["hole_1"], "insertion_m": [0.04], "voxel_m": 0.006}})
    ctx = cases.reach_context(study, load_default(), far)
    (case,) = cases.reach_cases(study, ctx, far)
    assert case.parts == [] and case.done is not None
    row = case.done
    assert row["status"] == "undockable" and row["error"]
    assert row["coverage"] == 0.0 and row["n_reachable"] == 0 and not any(row["reachable"])
    assert set(row["refused_by"]) == {"docking"} and len(row["unreachable_m"]) == row["n_voxels"] > 0
