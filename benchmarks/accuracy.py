"""Tracking accuracy on the shipped scenarios and on random lesion paths (a table of figures).

For each scenario: the headless simulation (fitted model in the controller, the physical
plant as the robot) and its tip error over the ``track`` frames, the largest RCM distance,
the cable range used, held frames, the median step time and the time ``dock`` took for its
entry (the median over all entries is printed at the end). The random scenarios cover the
range the controller must handle (``workstation.headless.random_scenarios``); entries the arm
cannot dock into and paths the tool cannot reach are listed as such.
Run: ``python benchmarks/accuracy.py [--random N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import numpy as np

from workstation.control import DockingError, dock
from workstation.headless import SimulationError, load_scenario, parse_scenario, random_scenario, run
from workstation.kinematics import RobotModel, load_default

SCENARIOS = Path(__file__).resolve().parents[1] / "assets" / "scenarios"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=12, help="number of random scenarios (seeds 0..N-1)")
    args = ap.parse_args()
    cases = [load_scenario(p) for p in sorted(SCENARIOS.glob("*.json"))]
    cases += [parse_scenario(random_scenario(seed)) for seed in range(args.random)]
    head = (
        f"{'scenario':<22} {'mean±std mm':>16} {'p99 mm':>8} {'max mm':>8} {'RCM max mm':>10} "
        f"{'cable mm':>12} {'held':>5} {'step µs':>8} {'dock ms':>8}"
    )
    print(head)
    print("-" * len(head))
    means, maxes, dock_ms = [], [], []
    robot = RobotModel(load_default())
    for sc in cases:
        t = time.perf_counter()
        with contextlib.suppress(DockingError):
            dock(robot, np.asarray(sc.entry.point_m), np.asarray(sc.entry.axis), sc.entry.insertion_m)
        dock_ms.append((time.perf_counter() - t) * 1e3)
        try:
            s, _ = run(sc)
        except (DockingError, SimulationError) as exc:
            print(f"{sc.name:<22} not run: {str(exc)[:90]}")
            continue
        means.append(s.tip_error_mean_m)
        maxes.append(s.tip_error_max_m)
        print(
            f"{sc.name:<22} {s.tip_error_mean_m * 1e3:>7.4f}±{s.tip_error_std_m * 1e3:<7.4f} "
            f"{s.tip_error_p99_m * 1e3:>8.4f} {s.tip_error_max_m * 1e3:>8.4f} {s.rcm_dist_max_m * 1e3:>10.4f} "
            f"{s.cable_min_m * 1e3:>5.2f}–{s.cable_max_m * 1e3:<5.2f} {s.held_frames:>5d} {s.step_us_median:>8.0f} "
            f"{dock_ms[-1]:>8.2f}"
        )
    if means:
        print("-" * len(head))
        print(
            f"{len(means)} runs: worst mean {max(means) * 1e3:.4f} mm, worst max {max(maxes) * 1e3:.4f} mm "
            "(report, 2014: 4.2 ± 2.1 mm mean, 10 mm max)"
        )
    print(
        f"dock: median {np.median(dock_ms):.2f} ms, max {max(dock_ms):.2f} ms over the {len(dock_ms)} entries "
        "(docked or refused)"
    )


if __name__ == "__main__":
    main()
