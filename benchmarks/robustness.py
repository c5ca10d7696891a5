"""Tip accuracy in random worlds: the distribution over worlds, scenarios and tip sensors (issue 14).

Families of worlds: ``example`` (the issue's example world, the ``realistic`` preset), ``realistic``
(``kinematics.world.random_world`` seeds 0..N-1: the preset's spread of arm, tool-mount,
registration and snake errors) and ``snake`` (the snake's errors only: hysteresis 0.4 mm, backlash
0.2 mm, stiffness ×0.92–1.08). In each world the seed scenario and ``--random`` random scenarios
(``headless.random_scenarios``) run with each sensor: ``none`` (the nominal model alone), ``fbg``
(0.1 mm, 100 Hz, 10 ms, snake base frame) and ``em`` (0.25 mm, 40 Hz, 20 ms, anatomy frame).
Printed per family, sensor and scenario set: the mean and the max true tip error over the
``track`` frames (median, 90th percentile and worst over the runs), the runs with wall contact,
the runs that could not run, and how many met the issue's target (EM: mean ≤ 0.2 mm and max ≤
0.6 mm; FBG: mean ≤ 0.1 mm and max ≤ 0.3 mm; no wall contact). ``--directional``: the controller
uses each world's direction-dependent snake model, fitted to its characterization (as
``workstation characterize`` + ``calibrate`` do). ``--pivot-poses N``: the poses of the pivot
calibration at docking (``entry.pivot_poses``; 0: none, the hole where the nominal model puts the
shaft; default: the scenario's), ``--pivot-tilt-deg`` (``entry.pivot_tilt_deg``).
Run: ``python benchmarks/robustness.py [--worlds N] [--random M] [--family ...] [--directional] [--jobs J]``.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

# Tiny matrices only: BLAS threads would contend with the workers for the CPUs.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from workstation.headless import SEED_SCENARIO, SimulationError, load_scenario, parse_scenario, random_scenario, run  # noqa: E402
from workstation.kinematics import DirectionalSnakeModel  # noqa: E402
from workstation.kinematics.calibration import CharacterizationData, fit_directional  # noqa: E402
from workstation.kinematics.snake_world import SnakeErrors, characterization_sweeps, sweep_program  # noqa: E402
from workstation.kinematics.world import REALISTIC, SensorSpec, WorldSpec, random_world  # noqa: E402

SENSORS = {
    "none": SensorSpec("none"),
    "fbg": SensorSpec("fbg", noise_m=0.0001, rate_hz=100.0, latency_s=0.01),
    "em": SensorSpec("em", noise_m=0.00025, rate_hz=40.0, latency_s=0.02),
}
#: The issue's targets per sensor: (mean, max) true tip error [m].
TARGETS = {"em": (0.2e-3, 0.6e-3), "fbg": (0.1e-3, 0.3e-3)}


def world(family: str, seed: int, sensor: str) -> WorldSpec:
    """World ``seed`` of ``family`` with ``sensor`` fitted (``example``: the issue's example world,
    the ``realistic`` preset, whatever the seed)."""
    if family == "example":
        return replace(REALISTIC, sensor=SENSORS[sensor])
    if family == "snake":
        stiffness = float(np.random.default_rng([seed, 15]).uniform(0.92, 1.08))
        return WorldSpec(
            seed=seed,
            snake=SnakeErrors(hysteresis_m=0.0004, backlash_m=0.0002, stiffness_scale=stiffness),
            sensor=SENSORS[sensor],
            name=f"snake_{seed}",
        )
    return random_world(seed, SENSORS[sensor])


def calibrated(family: str, seed: int) -> DirectionalSnakeModel:
    """The direction-dependent model of world ``seed``'s snake, as ``characterize`` + ``calibrate`` fit it."""
    spec = world(family, seed, "none")
    q, direction, tips = characterization_sweeps(spec.snake, 1e-4, spec.seed, sweep_program(points_per_mm=10))
    data = CharacterizationData(q, tips[:, 0], tips[:, 1], tips[:, 2], f"{family}_{seed}", direction)
    return fit_directional(data)[0]


Job = tuple[str, int, str, str, dict[str, Any] | None, float, DirectionalSnakeModel | None, dict[str, Any]]


def one(job: Job) -> dict[str, Any]:
    """One run: ``(family, world seed, sensor, scenario name, scenario dict or None for the seed,
    uncertainty, the controller's direction-dependent model or None, entry overrides of the pivot)``."""
    family, seed, sensor, name, data, uncertainty, model, pivot = job
    sc = load_scenario(SEED_SCENARIO) if data is None else parse_scenario(data)
    if uncertainty > 0:
        sc = sc.model_copy(update={"entry": sc.entry.model_copy(update={"uncertainty_m": uncertainty})})
    if pivot:
        sc = sc.model_copy(update={"entry": sc.entry.model_copy(update=pivot)})
    out: dict[str, Any] = {"family": family, "seed": seed, "sensor": sensor, "scenario": name}
    try:
        s, _ = run(sc, snake=model, world=world(family, seed, sensor))
    except SimulationError as exc:
        out["error"] = str(exc)
        return out
    out.update(mean=s.tip_error_mean_m, max=s.tip_error_max_m, wall=s.wall_contact_frames or 0)
    out["shaft"] = s.true_rcm_dist_max_m
    return out


def _stats(v: list[float]) -> str:
    a = np.asarray(v) * 1e3
    return f"{np.median(a):7.3f} {np.percentile(a, 90):7.3f} {a.max():7.3f}"


def _in_set(r: dict[str, Any], which: str) -> bool:
    return which == "all" or (r["scenario"] == "seed_lesion") == (which == "seed")


def _row(family: str, sensor: str, which: str, rs: list[dict[str, Any]]) -> str:
    """One line of the table: the runs ``rs`` of one family, sensor and scenario set."""
    ok = [r for r in rs if "error" not in r]
    target = TARGETS.get(sensor) if (sensor != "fbg" or family == "snake") else None
    met = "—"
    if target is not None:
        met = f"{sum(r['mean'] <= target[0] and r['max'] <= target[1] and r['wall'] == 0 for r in ok)}/{len(rs)}"
    figures = f"{_stats([r['mean'] for r in ok]):>27}  {_stats([r['max'] for r in ok]):>26}" if ok else " " * 55
    shaft = f"{_stats([r['shaft'] for r in ok]):>23}" if ok else " " * 23
    walls = sum(r["wall"] > 0 for r in ok)
    return (
        f"{family:<9} {sensor:<6} {which:<9} {len(rs):>4}  {figures}  {shaft}  {walls:>4} {len(rs) - len(ok):>6} "
        f"{met:>7}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=6, help="world seeds 0..N-1 (default 6)")
    ap.add_argument("--random", type=int, default=3, help="random scenarios (seeds 0..M-1) besides the seed path")
    ap.add_argument(
        "--family", default="example,realistic,snake", help="of example, realistic, snake (comma separated)"
    )
    ap.add_argument("--sensors", default="none,fbg,em", help="of none, fbg, em (comma separated)")
    ap.add_argument("--uncertainty-m", type=float, default=0.0, help="entry.uncertainty_m told to the controller")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (the machine is shared: default 1)")
    ap.add_argument(
        "--directional",
        action="store_true",
        help="the controller uses each world's calibrated direction-dependent snake model (characterize + calibrate)",
    )
    ap.add_argument(
        "--pivot-poses", type=int, default=None, help="entry.pivot_poses (0: no pivot calibration; default 8)"
    )
    ap.add_argument("--pivot-tilt-deg", type=float, default=None, help="entry.pivot_tilt_deg (default: the scenario's)")
    ap.add_argument("--runs", action="store_true", help="also print every run")
    args = ap.parse_args()
    families = [f for f in args.family.split(",") if f]
    sensors = [s for s in args.sensors.split(",") if s]
    for f in families:
        if f not in ("example", "realistic", "snake"):
            ap.error(f"--family: unknown {f!r}")
    for s in sensors:
        if s not in SENSORS:
            ap.error(f"--sensors: unknown {s!r}")
    scenarios: list[tuple[str, dict[str, Any] | None]] = [("seed_lesion", None)]
    scenarios += [(d["name"], d) for d in (random_scenario(k) for k in range(args.random))]
    seeds = {f: range(1) if f == "example" else range(args.worlds) for f in families}
    pivot = {
        k: v for k, v in (("pivot_poses", args.pivot_poses), ("pivot_tilt_deg", args.pivot_tilt_deg)) if v is not None
    }
    t0 = time.perf_counter()
    models: dict[tuple[str, int], DirectionalSnakeModel | None] = {
        (f, seed): calibrated(f, seed) if args.directional else None for f in families for seed in seeds[f]
    }
    if args.directional:
        print(f"calibrated {len(models)} worlds' snakes in {time.perf_counter() - t0:.0f} s")
    jobs: list[Job] = [
        (f, seed, s, name, data, args.uncertainty_m, models[f, seed], pivot)
        for f in families
        for s in sensors
        for seed in seeds[f]
        for name, data in scenarios
    ]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(one, jobs))
    else:
        results = [one(j) for j in jobs]
    elapsed = time.perf_counter() - t0
    if args.runs:
        for r in results:
            where = f"{r['family']:<9} {r['sensor']:<4} world {r['seed']:<3} {r['scenario']:<22}"
            if "error" in r:
                print(f"{where} not run: {r['error'][:80]}")
            else:
                print(
                    f"{where} mean {r['mean'] * 1e3:.4f} max {r['max'] * 1e3:.4f} mm, "
                    f"shaft {r['shaft'] * 1e3:.3f} mm, wall {r['wall']}"
                )
    head = (
        f"{'family':<9} {'sensor':<6} {'scenarios':<9} {'runs':>4}  {'mean err: med    p90    max':>27}  "
        f"{'max err: med    p90    max':>26}  {'shaft: med    p90    max':>23}  {'wall':>4} {'failed':>6} "
        f"{'target':>7}"
    )
    print(
        f"{len(results)} runs in {elapsed:.0f} s; tip errors in mm over the track frames; shaft: the true shaft's "
        f"largest distance from the true hole [mm] (clearance 1 mm); pivot calibration: {pivot or 'as the scenario'}"
    )
    print(head)
    print("-" * len(head))
    for f in families:
        for s in sensors:
            for which in ("seed", "random", "all"):
                rs = [r for r in results if r["family"] == f and r["sensor"] == s and _in_set(r, which)]
                if rs and not (which == "random" and args.random == 0):
                    print(_row(f, s, which, rs))
    print(
        "target: EM mean ≤ 0.2 mm and max ≤ 0.6 mm; FBG (snake errors only) mean ≤ 0.1 mm and max ≤ 0.3 mm; "
        "no wall contact (2017 hardware: 0.42 mm mean, 1.0 mm worst)"
    )


if __name__ == "__main__":
    main()
