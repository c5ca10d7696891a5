"""The cost of sweeping the lesion's coverage (``core.CoverageGrid``) on the shipped lesions.

Per lesion (the default ellipsoid, the irregular mesh) at 1 mm voxels and a 2 mm radius: the grid's
build (once, at start), one period's step alone, one ``CoverageTracker`` batch (13 periods of 125 Hz
at 5 mm/s, what the 10 Hz thread sweeps at a time) and ``simulate``'s per-frame column over its
shipped path (``sweep_counts``). Beside them, measured in the same run, the floor every period
already pays off the loop: one signed distance of the tip to the lesion wall (the snapshot's
``tip_outside_lesion_m``). Medians of repeated sweeps along a random walk through the lesion.
Run: ``python benchmarks/coverage_sweep.py`` (~10 s).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from workstation.core import ClosedSurface, CoverageGrid, anatomy_lesion
from workstation.headless import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PERIOD_STEP_M = 0.005 / 125.0  # 5 mm/s at 125 Hz


def walk(center: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """A smooth tip path of ``n`` periods at 5 mm/s wandering about ``center`` (±6 mm)."""
    heading = rng.normal(size=3)
    pts = [center.copy()]
    for _ in range(n - 1):
        heading += rng.normal(scale=0.3, size=3) - 0.05 * (pts[-1] - center) / PERIOD_STEP_M / 50
        heading /= np.linalg.norm(heading)
        pts.append(pts[-1] + PERIOD_STEP_M * heading)
    return np.array(pts)


def median_us(fn: object, reps: int) -> float:
    times = []
    for k in range(reps):
        t = time.perf_counter()
        fn(k)  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return float(np.median(times)) * 1e6


def measure(name: str, surf: ClosedSurface, rng: np.random.Generator) -> str:
    """One table row for the lesion ``surf``."""
    t = time.perf_counter()
    grid = CoverageGrid(surf)
    build_s = time.perf_counter() - t
    center = surf.vertices.mean(axis=0)
    path = walk(center, 13 * 400 + 1, rng)
    grid.sweep(path[:2])  # warm
    one = median_us(lambda k: grid.sweep(path[k : k + 2]), 400)
    grid.reset()
    batch = median_us(lambda k: grid.sweep(path[13 * k : 13 * k + 14]), 400)
    grid.reset()
    t = time.perf_counter()
    grid.sweep_counts(path)
    per_frame = (time.perf_counter() - t) / len(path) * 1e6
    surf.signed_distance(center)
    floor = median_us(lambda k: surf.signed_distance(path[k]), 400)
    return (
        f"{name:<18} | {grid.n_inside:>6} | {build_s:>5.2f} s | {one:>6.0f} µs | {batch:>7.0f} µs | "
        f"{per_frame:>17.1f} µs | {floor:>21.1f} µs"
    )


def main() -> None:
    rng = np.random.default_rng(0)
    print(
        f"{'lesion':<18} | {'voxels':>6} | {'build':>7} | {'1 period':>9} | {'13 periods':>10} | "
        f"{'per frame (simulate)':>20} | {'floor: 1 signed distance':>24}"
    )
    print(measure("default ellipsoid", anatomy_lesion(), rng))
    print(
        measure("irregular mesh", load_scenario(ROOT / "assets/scenarios/irregular_lesion.json").lesion_surface(), rng)
    )
    print("13 periods = one 10 Hz tracker batch at 125 Hz; its cost per period is the batch / 13.")


if __name__ == "__main__":
    main()
