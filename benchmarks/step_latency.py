"""Control step latency: FK + Jacobians, the QP solve, and the whole step (median and p99 µs).

Steps the controller along the seed scenario's closed lesion path (looped) from the docked
pose, one control period per frame, as the headless simulation does, and times each part of
every step with ``time.perf_counter``. Run: ``python benchmarks/step_latency.py [--steps N]``.

The figures to compare with the budget of ``docs/architecture.md``: FK + Jacobians + rows
≤ 60 µs, QP ≤ 60 µs, whole step ≤ 150 µs median / ≤ 500 µs p99.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from workstation.control import Controller, Polyline, dock
from workstation.headless import SEED_SCENARIO, load_scenario
from workstation.kinematics import RobotModel, load_default


def measure(n_steps: int) -> dict[str, np.ndarray]:
    sc = load_scenario(SEED_SCENARIO)
    robot = RobotModel(load_default())
    r = np.asarray(sc.entry.point_m)
    n = np.asarray(sc.entry.axis)
    q = dock(robot, r, n, sc.entry.insertion_m).q
    ctrl = Controller(robot, r, n, sc.controller_settings())
    dt = 1.0 / sc.rate_hz
    path = Polyline.through(np.vstack([robot.evaluate(q).p_tip, sc.path_array()]), closed=False)
    loop = Polyline.through(sc.path_array(), closed=True)
    t_lin, t_build, t_qp, t_step = (np.empty(n_steps) for _ in range(4))
    s = 0.0
    for k in range(n_steps):
        s += sc.speed_m_s * dt
        target = path.at(s) if s < path.length_m else loop.at((s - path.length_m) % loop.length_m)
        a = time.perf_counter()
        robot.linearize(q, r)
        b = time.perf_counter()
        prob, _ = ctrl.build(q, q, None, target, dt)
        c = time.perf_counter()
        ctrl.solver.solve(prob)
        d = time.perf_counter()
        res = ctrl.step(q, target, dt)
        e = time.perf_counter()
        t_lin[k], t_build[k], t_qp[k], t_step[k] = b - a, c - b, d - c, e - d
        if not res.ok:
            raise RuntimeError(f"step {k} held: {res.message}")
        q = res.q_next
    return {
        "FK + Jacobians (linearize)": t_lin * 1e6,
        "FK + Jacobians + rows + tasks (build)": t_build * 1e6,
        "QP: piqp update + solve + checks": t_qp * 1e6,
        "whole step (Controller.step)": t_step * 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12_000)
    args = ap.parse_args()
    figures = measure(args.steps)
    print(
        f"control step latency over {args.steps} steps of the seed scenario ({platform.python_version()}, "
        f"{platform.machine()})"
    )
    print(f"{'stage':<40} {'median µs':>10} {'p99 µs':>10} {'max µs':>10}")
    for name, t in figures.items():
        print(f"{name:<40} {np.median(t):>10.1f} {np.percentile(t, 99):>10.1f} {t.max():>10.1f}")


if __name__ == "__main__":
    main()
