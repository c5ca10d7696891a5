"""``workstation characterize --world W --out DATA.csv``: a characterization data set of a world's snake.

What a lab would record before using a snake: the cable motor swept through loading and
unloading cycles and partial loops (``snake_world.sweep_program``), the tip measured in the
snake base frame by a tracker with Gaussian noise (``--noise-m``, 1 σ per axis). The rows stay
in the order measured, with the motion's ``direction``, so ``workstation calibrate`` can fit the
direction-dependent model; the columns are the shipped data's (``q_sdm_m, tip_x_m, tip_y_m,
tip_z_m``) plus ``direction``.
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from workstation.headless.scenario import ScenarioError, load_world
from workstation.kinematics.snake_world import characterization_sweeps, sweep_program

COLUMNS = ("q_sdm_m", "direction", "tip_x_m", "tip_y_m", "tip_z_m")


def write_characterization(world: str, out: str | Path, noise_m: float = 1e-4, points_per_mm: int = 10) -> int:
    """Measure the world's snake (``points_per_mm`` samples per mm of motor travel) and write the CSV;
    returns the number of rows."""
    spec = load_world(world)
    program = sweep_program(points_per_mm=points_per_mm)
    q, direction, tips = characterization_sweeps(spec.snake, noise_m, seed=spec.seed, program=program)
    lines = [
        "# Characterization of a world's snake (workstation characterize): loading and unloading sweeps",
        f"# world: {spec.name} (seed {spec.seed}); snake: {asdict(spec.snake)}",
        f"# noise: Gaussian, sigma = {noise_m} m per axis (x, y, z); rows in the order measured",
        "# frame: snake base (z along the shaft, x in the bending plane); units: m",
        "# direction: +1 loading, -1 unloading (the motor's last motion)",
        ",".join(COLUMNS),
    ]
    rows = np.column_stack([q, direction, tips])
    lines += [f"{r[0]!r},{int(r[1])},{r[2]!r},{r[3]!r},{r[4]!r}" for r in rows.tolist()]
    Path(out).write_text("\n".join(lines) + "\n")
    return len(rows)


def main_characterize(world: str, out: str, noise_m: float = 1e-4, points_per_mm: int = 10) -> int:
    """CLI entry: errors as one line, exit code 2."""
    if not (0.0 <= noise_m <= 0.005):
        print(f"error: --noise-m must be in [0, 0.005] m, got {noise_m}", file=sys.stderr)
        return 2
    if not (1 <= points_per_mm <= 100):
        print(f"error: --points-per-mm must be in [1, 100], got {points_per_mm}", file=sys.stderr)
        return 2
    try:
        n = write_characterization(world, out, noise_m, points_per_mm)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {n} samples of the world's snake (loading and unloading sweeps, noise {noise_m * 1e3:.2f} mm)")
    return 0
