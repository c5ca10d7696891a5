"""A study's cases (one row of ``results.parquet`` each) and their tasks (what one Ray worker runs).

A case's id is a hash of every input that decides its result: its own parameters, the snake
model, the controller's settings and the anatomy (reach) or the scenario dict (robustness). So
``--resume`` skips exactly the cases whose inputs have not changed. Reach cases are split into
chunks of voxels (one task each, a fixed size, never the worker count); a robustness case is
one task.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from workstation.control import DockingError
from workstation.core import DEFAULT_ANATOMY, Anatomy
from workstation.kinematics import SnakeModel
from workstation.studies import reach, robustness
from workstation.studies.study import Study


@dataclass
class Case:
    """One case: its id, its place in the study, its input columns and its tasks' arguments.

    Attributes:
        case_id: hash of its inputs (16 hex digits).
        index: its place in the study (rows are written in this order).
        inputs: the row's input columns (JSON values).
        parts: one argument tuple per task (reach: ``(entry, start, stop)``; robustness:
            ``(scenario dict,)``); empty when the case is decided on the driver (``done``).
        done: the finished row of a case decided without tasks (a hole that cannot be docked).
    """

    case_id: str
    index: int
    inputs: dict[str, Any]
    parts: list[tuple[Any, ...]]
    done: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def digest(obj: Any) -> str:
    """16 hex digits of the SHA-256 of ``obj``'s canonical JSON."""
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_jsonable)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _jsonable(o: Any) -> Any:
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON: {type(o).__name__}")


def reach_context(study: Study, snake: SnakeModel, anatomy: Anatomy = DEFAULT_ANATOMY) -> reach.ReachContext:
    """The reach tasks' shared inputs (the object store's copy)."""
    spec = study.reach
    assert spec is not None
    return reach.ReachContext(
        snake=snake,
        settings=spec.settings(),
        voxels_m=reach.lesion_voxels(anatomy, spec.voxel_m),
        speed_m_s=spec.speed_m_s,
        hold_s=spec.hold_s,
        tolerance_m=spec.tolerance_m,
        lag_limit_m=spec.lag_limit_m,
    )


def reach_cases(study: Study, ctx: reach.ReachContext, anatomy: Anatomy = DEFAULT_ANATOMY) -> list[Case]:
    """One case per (hole, insertion), docked here (a millisecond each); a hole that cannot be
    docked is a finished case (``status = "undockable"``) with its reason."""
    spec = study.reach
    assert spec is not None
    holes = {h.name: h for h in anatomy.holes()}
    common = {
        "kind": "reach",
        "snake": ctx.snake.to_dict(),
        "settings": dataclasses.asdict(ctx.settings),
        "anatomy": dataclasses.asdict(anatomy),
        "dry_run": [ctx.speed_m_s, ctx.hold_s, ctx.tolerance_m, ctx.lag_limit_m, reach.RATE_HZ, spec.chunk_voxels],
    }
    n_vox = len(ctx.voxels_m)
    cases: list[Case] = []
    for name in spec.hole_names():
        h = holes[name]
        for depth in spec.insertion_m:
            inputs = {
                "hole": name,
                "hole_index": list(holes).index(name),
                "entry_point_m": list(h.point_m),
                "entry_axis": list(h.axis),
                "insertion_m": depth,
                "voxel_m": spec.voxel_m,
                "speed_m_s": spec.speed_m_s,
                "hold_s": spec.hold_s,
                "entry_cone_deg": ctx.settings.entry_cone_deg,
            }
            case = Case(digest({**common, **inputs}), len(cases), inputs, [])
            try:
                entry = reach.dock_entry(ctx.snake, name, h.point_m, h.axis, depth)
            except DockingError as exc:
                case.done = reach_row(case, ctx, [], status="undockable", error=str(exc))
            else:
                size = spec.chunk_voxels
                case.parts = [(entry, a, min(a + size, n_vox)) for a in range(0, n_vox, size)]
            cases.append(case)
    return cases


def robustness_cases(study: Study, snake: SnakeModel) -> list[Case]:
    """One case per (scenario, run, sensor), in that order; a scenario with its own world: one per run
    (sensor ``"scenario"``, its world's)."""
    spec = study.robustness
    assert spec is not None
    cases: list[Case] = []
    for label, base in study.scenario_sources():
        own_world = base is not None and "world" in base
        for r in range(spec.runs):
            seed = robustness.case_seed(study.seed, label if base is None else digest(base), r)
            for sensor in [robustness.OWN_WORLD] if own_world else spec.sensors:
                sc = robustness.case_scenario(base, seed, sensor, spec.world)
                inputs = {
                    "scenario": label if base is None else str(base["name"]),
                    "source": label,
                    "case_name": str(sc["name"]),
                    "run": r,
                    "sensor": sensor,
                    "seed": None if own_world else seed,
                    "world": None if "world" not in sc else json.dumps(sc["world"], sort_keys=True),
                }
                key = {"kind": "robustness", "snake": snake.to_dict(), "scenario": sc, **inputs}
                cases.append(Case(digest(key), len(cases), inputs, [(sc,)]))
    return cases


def reach_row(
    case: Case, ctx: reach.ReachContext, parts: list[dict[str, Any]], status: str = "ok", error: str = ""
) -> dict[str, Any]:
    """The finished row of a reach case from its chunks' results (in chunk order)."""
    voxels = ctx.voxels_m
    if status == "ok":
        reachable = [v for p in parts for v in p["reachable"]]
        refused = [v for p in parts for v in p["refused_by"]]
        why = [v for p in parts for v in p["why"]]
        tilt = [v for p in parts for v in p["tilt_deg"]]
        steps = sum(int(p["steps"]) for p in parts)
    else:
        what = "docking" if status == "undockable" else "failed"
        reachable, refused, why = [False] * len(voxels), [what] * len(voxels), [error] * len(voxels)
        tilt, steps = [math.nan] * len(voxels), 0
    n_ok = sum(reachable)
    held = [t for t, ok in zip(tilt, reachable, strict=True) if ok]
    return {
        **case.inputs,
        "case_id": case.case_id,
        "index": case.index,
        "status": status,
        "error": error,
        "n_voxels": len(voxels),
        "n_reachable": n_ok,
        "coverage": n_ok / len(voxels) if status == "ok" and len(voxels) else (0.0 if status == "undockable" else None),
        "tilt_mean_deg": sum(held) / len(held) if held else None,
        "tilt_max_deg": max(held) if held else None,
        "steps": steps,
        "voxels_m": voxels.tolist(),
        "reachable": reachable,
        "refused_by": refused,
        "why": why,
        "unreachable_m": [p for p, ok in zip(voxels.tolist(), reachable, strict=True) if not ok],
    }
