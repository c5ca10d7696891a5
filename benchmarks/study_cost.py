"""What one study case costs, and how it grows: a reach case against its voxel count, a robustness
run against its path length (one process, no Ray: the work a worker does per case).

Reach: hole_1 at 40 mm with the shipped study's settings (``assets/studies/reach.toml``), the
lesion at 3, 2 and 1.5 mm voxels, in the study's chunks. The floor beside it: the same number
of controller steps timed alone (``Controller.step`` on the docked pose), so the per-voxel cost
reads as steps × step time + the checks around them.
Robustness: ``headless.run`` of random scenarios (``headless.random_scenario``), whose paths
differ in length; the cost per frame is the floor there.
Run: ``python benchmarks/study_cost.py [--voxels 0.003 0.002 0.0015] [--runs 6]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from workstation.control import Controller, DockingError, Polyline
from workstation.core import DEFAULT_ANATOMY
from workstation.headless import SimulationError, parse_scenario, random_scenario, run
from workstation.kinematics import RobotModel, load_default
from workstation.studies import load_study
from workstation.studies.cases import reach_context
from workstation.studies.reach import check_chunk, dock_entry

STUDY = Path(__file__).resolve().parents[1] / "assets" / "studies" / "reach.toml"


def reach_cost(voxel_m: float) -> tuple[int, float, int, float]:
    """``(voxels, seconds for the case, controller steps, µs per step alone)`` for hole_1 at 40 mm."""
    study = load_study(STUDY)
    assert study.reach is not None
    spec = study.reach.model_copy(update={"voxel_m": voxel_m})
    study = study.model_copy(update={"reach": spec})
    snake = load_default()
    ctx = reach_context(study, snake)
    h = DEFAULT_ANATOMY.holes()[0]
    entry = dock_entry(snake, h.name, h.point_m, h.axis, 0.04)
    n = len(ctx.voxels_m)
    size = spec.chunk_voxels
    t0 = time.perf_counter()
    steps = 0
    for a in range(0, n, size):
        steps += int(check_chunk(ctx, entry, a, min(a + size, n))["steps"])
    case_s = time.perf_counter() - t0
    # The floor: steps alone, toward a point 1 mm from the docked tip (no checks, no bookkeeping).
    robot = RobotModel(snake)
    ctrl = Controller(robot, np.asarray(h.point_m), np.asarray(h.axis), ctx.settings)
    q = np.asarray(entry.q_docked)
    goal = robot.tip_position(q) + 1e-3 * np.asarray(h.axis)
    k = min(steps, 2000)
    t1 = time.perf_counter()
    for _ in range(k):
        ctrl.step(q, goal, 1 / 125)
    step_us = (time.perf_counter() - t1) / k * 1e6
    return n, case_s, steps, step_us


def robustness_cost(seed: int) -> tuple[str, float, int, float]:
    """``(name, path length [m], frames, seconds)`` of one headless run of a random scenario."""
    sc = parse_scenario(random_scenario(seed))
    length = Polyline.through(sc.path_array(), closed=sc.closed).length_m
    t0 = time.perf_counter()
    summary, _ = run(sc)
    return sc.name, length, summary.frames, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxels", type=float, nargs="*", default=[0.003, 0.002, 0.0015], help="voxel edges [m]")
    ap.add_argument("--runs", type=int, default=6, help="random scenarios (seeds 0..N-1)")
    args = ap.parse_args()
    Controller(RobotModel(load_default()), np.array([0.45, 0.1, 0.1]), np.array([0.0, 0.0, -1.0]))  # kernel
    print("reach case (hole_1, 40 mm, 20° cone, 5 mm/s, hold 0.2 s), one process")
    head = f"{'voxel':>7} {'voxels':>7} {'case s':>8} {'ms/voxel':>9} {'steps/voxel':>12}"
    print(f"{head} {'µs/step':>8} {'floor µs':>9}")
    for v in args.voxels:
        n, case_s, steps, floor_us = reach_cost(v)
        print(
            f"{v * 1000:>5.1f}mm {n:>7} {case_s:>8.2f} {case_s / n * 1000:>9.2f} {steps / n:>12.1f} "
            f"{case_s / steps * 1e6:>8.1f} {floor_us:>9.1f}"
        )
    print("\nrobustness run (headless.run, random scenarios), one process")
    print(f"{'scenario':<24} {'path mm':>8} {'frames':>7} {'run s':>7} {'µs/frame':>9}")
    lengths, times = [], []
    for seed in range(args.runs):
        try:
            name, length, frames, secs = robustness_cost(seed)
        except (SimulationError, DockingError) as exc:  # an entry or a path the robot cannot take: no run
            print(f"random seed {seed:<13} refused before any motion: {str(exc)[:60]}…")
            continue
        lengths.append(length)
        times.append(secs)
        print(f"{name:<24} {length * 1000:>8.1f} {frames:>7} {secs:>7.2f} {secs / frames * 1e6:>9.1f}")
    if len(lengths) >= 2:
        slope, icpt = np.polyfit(np.asarray(lengths) * 1000, times, 1)
        r = float(np.corrcoef(lengths, times)[0, 1])
        print(f"fit: run s = {slope * 1000:.2f} ms per mm of path + {icpt:.3f} s (r = {r:.2f})")


if __name__ == "__main__":
    main()
