"""Robustness: one headless run (``headless.run``) per case, its error figures as a row.

A case is (scenario, run, sensor). Its scenario is the file's or, for the random set,
``headless.random_scenario(seed)``; the seed derives from the study's seed, the scenario and the
run (``case_seed``), never from the worker, and is shared by a run's sensors so they meet the
same world. A scenario file's own ``"world"`` goes to the run unchanged (one case per run, sensor
``"scenario"``); for the others, where scenarios take worlds, the study's ``world`` and each
sensor make the case's world (``case_world``). ``headless.run`` is the one entry point either way.
"""

from __future__ import annotations

import copy
import hashlib
import time
from typing import Any

import numpy as np

from workstation.control import DockingError, Polyline
from workstation.headless import ScenarioError, SimulationError, parse_scenario, random_scenario, run
from workstation.kinematics import SnakeModel

#: A scenario file's own world decides the sensor: the ``sensor`` label of its cases.
OWN_WORLD = "scenario"
#: Each sensor kind's figures in a study's world, unless its ``sensor`` table gives its own (the
#: world's schema defaults to a perfect sensor): docs/world.md's EM tracker (0.25 mm, 40 Hz,
#: 20 ms) and FBG fibre (0.1 mm, 100 Hz, 10 ms).
SENSOR_SETTINGS: dict[str, dict[str, float]] = {
    "none": {},
    "em": {"noise_m": 0.00025, "rate_hz": 40.0, "latency_s": 0.02},
    "fbg": {"noise_m": 0.0001, "rate_hz": 100.0, "latency_s": 0.01},
}


def case_seed(study_seed: int, scenario: str, run_index: int) -> int:
    """A 32-bit seed for one run of one scenario (the same for every sensor and worker; 32 bits, the
    range a world's ``seed`` takes)."""
    digest = hashlib.sha256(f"{study_seed}:{scenario}:{run_index}".encode()).digest()
    return int.from_bytes(digest[:4], "big")


def case_world(world: str | dict[str, Any] | None, seed: int, sensor: str) -> dict[str, Any] | None:
    """The ``"world"`` of one case of a scenario without a world of its own: the study's world (a
    preset's name as ``{"preset": name}``) with this run's ``seed`` and the case's sensor
    (``SENSOR_SETTINGS[sensor]``, then the table's ``sensor`` keys, ``kind`` = the sensor); None
    without a study world and without a sensor."""
    if world is None and sensor == "none":
        return None
    out: dict[str, Any] = {"preset": world} if isinstance(world, str) else copy.deepcopy(world or {})
    out["seed"] = seed
    out["sensor"] = {**SENSOR_SETTINGS[sensor], **out.get("sensor", {}), "kind": sensor}
    return out


def case_scenario(
    base: dict[str, Any] | None, seed: int, sensor: str, world: str | dict[str, Any] | None
) -> dict[str, Any]:
    """The scenario dict of one case (``base`` None: the random set's scenario for ``seed``). A
    ``base`` with its own ``"world"`` is returned as it is (a copy): its world reaches the run unchanged."""
    if base is not None and "world" in base:
        return copy.deepcopy(base)
    sc = random_scenario(seed) if base is None else copy.deepcopy(base)
    w = case_world(world, seed, sensor)
    if w is not None:
        sc["world"] = w
    return sc


#: Result columns of a robustness row (None where the run failed).
RESULT_COLUMNS = (
    "path_length_m",
    "frames",
    "track_frames",
    "duration_s",
    "tip_error_mean_m",
    "tip_error_p99_m",
    "tip_error_max_m",
    "rcm_dist_max_m",
    "held_frames",
    "wall_contact_frames",
    "true_rcm_dist_max_m",
    "failures",
    "step_us_median",
)


def run_case(snake: SnakeModel, scenario: dict[str, Any]) -> dict[str, Any]:
    """Run one case; ``status`` is ``ok`` or ``failed`` (with the one-line ``error``)."""
    out: dict[str, Any] = dict.fromkeys(RESULT_COLUMNS)
    t0 = time.perf_counter()
    try:
        sc = parse_scenario(scenario)
        path = sc.path_array()
        out["path_length_m"] = Polyline.through(path, closed=sc.closed).length_m
        summary, _ = run(sc, snake=snake)
    except (ScenarioError, SimulationError) as exc:
        return {**out, "status": "failed", "error": str(exc), "run_s": time.perf_counter() - t0}
    except DockingError as exc:
        return {**out, "status": "failed", "error": f"entry: {exc}", "run_s": time.perf_counter() - t0}
    out.update(
        frames=summary.frames,
        track_frames=summary.track_frames,
        duration_s=summary.duration_s,
        tip_error_mean_m=summary.tip_error_mean_m,
        tip_error_p99_m=summary.tip_error_p99_m,
        tip_error_max_m=summary.tip_error_max_m,
        rcm_dist_max_m=summary.rcm_dist_max_m,
        held_frames=summary.held_frames,
        # A world run counts the frames the true shaft touches the hole's wall; without a world: None.
        wall_contact_frames=summary.wall_contact_frames,
        # The true shaft's largest distance from the true hole center, and what went wrong (a world run's).
        true_rcm_dist_max_m=summary.true_rcm_dist_max_m,
        failures="; ".join(summary.failures) if summary.world is not None else None,
        step_us_median=summary.step_us_median,
    )
    return {**out, "status": "ok", "error": "", "run_s": time.perf_counter() - t0}


def distribution(values: list[float]) -> dict[str, float | None]:
    """Mean, median, p90 and max of ``values`` (None for all when empty)."""
    if not values:
        return {"mean": None, "p50": None, "p90": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {
        "mean": float(a.mean()),
        "p50": float(np.percentile(a, 50)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
    }
