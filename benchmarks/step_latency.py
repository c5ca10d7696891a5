"""Control step latency: the stages and the whole step (median and p99 µs); ``--peers`` against mink and pink.

Steps the controller along the seed scenario's closed lesion path (looped) from the docked pose,
one control period per frame, as the headless simulation does, and times each part of every
step with ``time.perf_counter``: the compiled path (``control.kernel``, the default) and the NumPy
path (``compiled=False``). Run: ``python benchmarks/step_latency.py [--steps N]``.

``--peers`` (needs the ``[bench]`` extra) runs in this one process, alternating in blocks, our
``Controller.step`` and mink's and pink's differential-IK step of the same UR5 + cable
(``benchmarks/ik_peers.py``: position task, configuration and velocity limits, daqp) along the same
target path, and prints medians, p99s and ratios; then our QP solved by piqp and by daqp; then a
sanity check that the three models and steps move the tip the same way.

``--fixtures`` times the step with virtual fixtures on (the NumPy path) along the shipped raster that
runs 4 mm past the irregular lesion's wall, against the fixture-free step (compiled and NumPy) on the
same targets in the same run, and the fixture parts of the step (rows, projection, post-solve check).
"""

from __future__ import annotations

import argparse
import logging
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from workstation.control import Controller, Polyline, dock
from workstation.headless import SEED_SCENARIO, load_scenario
from workstation.kinematics import RobotModel, load_default


def _setup(n_steps: int) -> tuple[Any, RobotModel, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], float]:
    """``(scenario, robot, r, n, q_docked, targets, dt)``: the seed path from the docked tip, looped."""
    sc = load_scenario(SEED_SCENARIO)
    robot = RobotModel(load_default())
    r = np.asarray(sc.entry.point_m)
    n = np.asarray(sc.entry.axis)
    q = dock(robot, r, n, sc.entry.insertion_m).q
    dt = 1.0 / sc.rate_hz
    path = Polyline.through(np.vstack([robot.evaluate(q).p_tip, sc.path_array()]), closed=False)
    loop = Polyline.through(sc.path_array(), closed=True)
    targets = []
    s = 0.0
    for _ in range(n_steps):
        s += sc.speed_m_s * dt
        targets.append(path.at(s) if s < path.length_m else loop.at((s - path.length_m) % loop.length_m))
    return sc, robot, r, n, q, targets, dt


def measure(n_steps: int) -> dict[str, np.ndarray]:
    """Per-stage times [µs] of both paths, each stage run on the state the whole step then starts from."""
    sc, robot, r, n, q0, targets, dt = _setup(n_steps)
    out: dict[str, np.ndarray] = {}
    ctrl = Controller(robot, r, n, sc.controller_settings())
    f = ctrl._fused
    k = f.kernel
    t_build, t_qp, t_accept, t_step = (np.empty(n_steps) for _ in range(4))
    result = np.empty(17)
    q = q0.copy()
    for i, target in enumerate(targets):
        qk = q.copy()
        a = time.perf_counter()
        k.build(qk, q, f.tip_start, True, target, dt, f.cst, f.scratch, f.out)
        b = time.perf_counter()
        _, x, _ = ctrl.solver.run(f.P, f.c, f.G, f.h_l, f.h_u, f.x_l, f.x_u, True)
        c = time.perf_counter()
        k.accept(x, qk, q, f.tip_start, True, dt, 1e-7, f.cst, f.scratch, f.out, result)
        d = time.perf_counter()
        res = ctrl.step(q, target, dt)
        e = time.perf_counter()
        t_build[i], t_qp[i], t_accept[i], t_step[i] = b - a, c - b, d - c, e - d
        if not res.ok:
            raise RuntimeError(f"step {i} held: {res.message}")
        q = res.q_next
    out["compiled: FK + Jacobians + rows + tasks (kernel.build)"] = t_build * 1e6
    out["compiled: QP: piqp update + solve"] = t_qp * 1e6
    out["compiled: row check + true-kinematics check (kernel.accept)"] = t_accept * 1e6
    out["compiled: whole step (Controller.step)"] = t_step * 1e6

    ctrl = Controller(robot, r, n, sc.controller_settings(), compiled=False)
    t_lin, t_bld, t_qp, t_step = (np.empty(n_steps) for _ in range(4))
    q = q0.copy()
    for i, target in enumerate(targets):
        a = time.perf_counter()
        robot.linearize(q, r)
        b = time.perf_counter()
        prob, _ = ctrl.build(q, q, None, target, dt)
        c = time.perf_counter()
        ctrl.solver.solve(prob)
        d = time.perf_counter()
        res = ctrl.step(q, target, dt)
        e = time.perf_counter()
        t_lin[i], t_bld[i], t_qp[i], t_step[i] = b - a, c - b, d - c, e - d
        if not res.ok:
            raise RuntimeError(f"step {i} held: {res.message}")
        q = res.q_next
    out["NumPy: FK + Jacobians (linearize)"] = t_lin * 1e6
    out["NumPy: FK + Jacobians + rows + tasks (build)"] = t_bld * 1e6
    out["NumPy: QP: piqp update + solve + checks"] = t_qp * 1e6
    out["NumPy: whole step (Controller.step)"] = t_step * 1e6
    return out


def _raster(n_steps: int) -> tuple[Any, RobotModel, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], float]:
    """``(scenario, robot, r, n, q_docked, targets, dt)`` along the irregular lesion's raster (looped)."""
    from workstation.headless.scenario import load_scenario as load

    sc = load(Path(__file__).resolve().parents[1] / "assets" / "scenarios" / "irregular_lesion.json")
    robot = RobotModel(load_default())
    r, n = np.asarray(sc.entry.point_m), np.asarray(sc.entry.axis)
    q = dock(robot, r, n, sc.entry.insertion_m).q
    dt = 1.0 / sc.rate_hz
    path = np.vstack([robot.evaluate(q).p_tip, sc.path_array()])
    line = Polyline.through(np.vstack([path, path[1:][::-1]]), closed=False)  # there and back, looped
    targets = [line.at((k * sc.speed_m_s * dt) % line.length_m) for k in range(1, n_steps + 1)]
    return sc, robot, r, n, q, targets, dt


def measure_fixtures(n_steps: int) -> dict[str, np.ndarray]:
    """Whole-step times [µs] with and without fixtures on the raster, and the tip fixture's parts."""
    from workstation.control import BodySpec, FixtureSpec, PlaneSpec, build_fixtures

    sc, robot, r, n, q0, targets, dt = _raster(n_steps)
    lesion = sc.lesion_surface()
    tip0 = robot.evaluate(q0).p_tip
    e = np.cross(n, (0.0, 0.0, 1.0))
    e /= np.linalg.norm(e)
    planes = (PlaneSpec(tuple(tip0 - 0.01 * e), tuple(e)), PlaneSpec(tuple(tip0 + 0.01 * e), tuple(-e)))
    variants = {
        "no fixtures, compiled (the floor)": (FixtureSpec(), None),
        "no fixtures, NumPy path": (FixtureSpec(), False),
        "tip_in_lesion (6 rows)": (FixtureSpec(tip_in_lesion_m=3e-4), None),
        "tip_in_lesion + body_in_lesion (6 + 9 rows)": (FixtureSpec(3e-4, BodySpec()), None),
        "two planes (2 rows)": (FixtureSpec(planes=planes), None),
    }
    out: dict[str, np.ndarray] = {}
    parts = {k: np.empty(n_steps) for k in ("rows", "project", "check")}
    for name, (spec, compiled) in variants.items():
        fx = build_fixtures(spec, robot, lesion, r, n)
        ctrl = Controller(robot, r, n, sc.controller_settings(), compiled=compiled, fixtures=fx)
        t = np.empty(n_steps)
        q = q0.copy()
        for i, target in enumerate(targets):
            if name.startswith("tip_in_lesion (") and fx:
                a = time.perf_counter()
                fx[0].project(target)
                b = time.perf_counter()
                _, ctx = ctrl.build(q, q, None, target, dt)
                c = time.perf_counter()
                fx[0].rows(ctx)
                d = time.perf_counter()
                fx[0].excess_m(q, ctx.state.p_tip)
                parts["project"][i], parts["rows"][i], parts["check"][i] = b - a, d - c, time.perf_counter() - d
            a = time.perf_counter()
            res = ctrl.step(q, target, dt)
            t[i] = time.perf_counter() - a
            if not res.ok:
                raise RuntimeError(f"{name}: step {i} held: {res.message}")
            q = res.q_next
        out[f"whole step, {name}"] = t * 1e6
    out["tip_in_lesion: its rows (nearest walls + facet neighbours)"] = parts["rows"] * 1e6
    out["tip_in_lesion: the target's projection"] = parts["project"] * 1e6
    out["tip_in_lesion: the post-solve check (one query)"] = parts["check"] * 1e6
    return out


def _row(name: str, t: np.ndarray, width: int = 58) -> str:
    return f"{name:<{width}} {np.median(t):>10.1f} {np.percentile(t, 99):>10.1f} {t.max():>10.1f}"


def peers(n_steps: int, block: int) -> None:
    """The side-by-side run (module docstring)."""
    import ik_peers  # benchmarks/ik_peers.py, beside this script (on sys.path as the script's folder)

    # pink logs a warning whenever the cable ends 1e-6 m beyond its range; printing it is not the step.
    logging.disable(logging.WARNING)
    sc, robot, r, n, q0, targets, dt = _setup(n_steps)
    ours = Controller(robot, r, n, sc.controller_settings())
    mink_step, pink_step = ik_peers.peers(robot, q0, dt)
    state = {"ours": q0.copy()}

    def step_ours(target: np.ndarray) -> None:
        res = ours.step(state["ours"], target, dt)
        if not res.ok:
            raise RuntimeError(res.message)
        state["ours"] = res.q_next

    runners = {"ours (piqp)": step_ours, "mink (daqp)": mink_step.step, "pink (daqp)": pink_step.step}
    times: dict[str, list[float]] = {name: [] for name in runners}
    errors: dict[str, list[float]] = {name: [] for name in runners}
    tips = {
        "ours (piqp)": lambda: robot.evaluate(state["ours"]).p_tip,
        "mink (daqp)": mink_step.tip,
        "pink (daqp)": pink_step.tip,
    }
    order = list(runners)
    for b0 in range(0, n_steps, block):
        for name in order:
            run = runners[name]
            for i in range(b0, min(b0 + block, n_steps)):
                t = time.perf_counter()
                run(targets[i])
                times[name].append(time.perf_counter() - t)
            errors[name].append(float(np.linalg.norm(tips[name]() - targets[min(b0 + block, n_steps) - 1])))
        order = order[1:] + order[:1]  # each goes first in turn
    med = {k: float(np.median(v[block:])) * 1e6 for k, v in times.items()}
    p99 = {k: float(np.percentile(v[block:], 99)) * 1e6 for k, v in times.items()}
    print(
        f"\nthe step side by side: {n_steps} steps each along the seed path, alternating in blocks of {block} "
        f"(the first block of each left out)"
    )
    print(f"{'step':<14} {'median µs':>10} {'p99 µs':>10} {'tip error at block ends, median mm':>36}")
    for name in runners:
        print(f"{name:<14} {med[name]:>10.1f} {p99[name]:>10.1f} {np.median(errors[name]) * 1e3:>36.5f}")
    for other in ("mink (daqp)", "pink (daqp)"):
        print(
            f"ours / {other.split()[0]:<5}: median {med['ours (piqp)'] / med[other]:.2f}, "
            f"p99 {p99['ours (piqp)'] / p99[other]:.2f}"
        )
    _solvers_on_our_qp(robot, r, n, sc, q0, targets[: min(n_steps, 2000)], dt)
    _sanity(robot, r, n, sc, q0, _setup(2000)[5], dt, mink_step, pink_step)


def _solvers_on_our_qp(robot: RobotModel, r, n, sc, q0, targets, dt: float) -> None:
    """piqp (as the step runs it) and daqp on the same QPs, built by the kernel along the path."""
    import daqp

    ctrl = Controller(robot, r, n, sc.controller_settings())
    f = ctrl._fused
    k = f.kernel
    q = q0.copy()
    t_piqp, t_daqp, dx = [], [], []
    for target in targets:
        qk = q.copy()
        k.build(qk, q, f.tip_start, True, target, dt, f.cst, f.scratch, f.out)
        t = time.perf_counter()
        _, x, _ = ctrl.solver.run(f.P, f.c, f.G, f.h_l, f.h_u, f.x_l, f.x_u, True)
        t_piqp.append(time.perf_counter() - t)
        H = np.ascontiguousarray(f.P)
        A = np.ascontiguousarray(f.G)
        bu = np.minimum(np.concatenate((f.x_u, f.h_u)), 1e30)
        bl = np.maximum(np.concatenate((f.x_l, f.h_l)), -1e30)
        sense = np.zeros(len(bu), dtype=np.intc)
        t = time.perf_counter()
        xd, _, flag, _ = daqp.solve(H, f.c.copy(), A, bu, bl, sense)
        t_daqp.append(time.perf_counter() - t)
        if flag > 0:
            dx.append(float(np.abs(np.asarray(xd) - x).max()))
        res = ctrl.step(q, target, dt)
        q = res.q_next
    tp, td = np.array(t_piqp) * 1e6, np.array(t_daqp) * 1e6
    print(f"\nour QP (7 variables, {ctrl.n_rows} rows + 7 bounds) along the path, {len(targets)} solves:")
    print(f"  piqp (update + solve, as the step): median {np.median(tp):.1f} µs, p99 {np.percentile(tp, 99):.1f}")
    print(f"  daqp (solve from the same arrays):  median {np.median(td):.1f} µs, p99 {np.percentile(td, 99):.1f}")
    print(f"  piqp / daqp median {np.median(tp) / np.median(td):.2f}; largest |x_piqp − x_daqp| {max(dx):.2e} mm")


def _sanity(robot: RobotModel, r, n, sc, q0, targets, dt: float, mink_step: Any, pink_step: Any) -> None:
    """The same robot and the same kind of step: tips at random poses; one step's tip motion from a few states."""
    rng = np.random.default_rng(0)
    fk = 0.0
    for _ in range(20):
        q = np.append(rng.uniform(-np.pi, np.pi, 6), 0.0)
        mink_step.set_q(q)
        pink_step.set_q(q)
        p = robot.evaluate(q).p_tip
        fk = max(fk, float(np.abs(mink_step.tip() - p).max()), float(np.abs(pink_step.tip() - p).max()))
    print(f"\nsanity: the three models' tips at 20 random poses (cable 0) agree within {fk:.1e} m")
    ctrl = Controller(robot, r, n, sc.controller_settings())
    q = q0.copy()
    print(
        "one step toward the next target from states on our run along the path (theirs: the same arm joints, their"
        " slide at 0): the tip's motion vs the wanted one [µm]"
    )
    worst = {"ours": 0.0, mink_step.name: 0.0, pink_step.name: 0.0}
    # From frame 800 on: on the path. (On the straight approach from the docked pose our tip trails the
    # reference by ~6 µm, the posture task's pull on the cable against the tip.)
    for i, target in enumerate(targets[:2000]):
        tip = robot.evaluate(q).p_tip
        res = ctrl.step(q, target, dt)
        if i >= 800 and i % 200 == 0:
            wanted = target - tip
            moved = {"ours": robot.evaluate(res.q_next).p_tip - tip}
            state = q.copy()
            state[6] = 0.0
            for peer in (mink_step, pink_step):
                peer.set_q(state)
                start = peer.tip()
                peer.step(start + wanted)
                moved[peer.name] = peer.tip() - start
            parts = []
            for name, d in moved.items():
                worst[name] = max(worst[name], float(np.linalg.norm(d - wanted)))
                parts.append(f"{name} {np.round(d * 1e6, 2).tolist()}")
            print(f"  frame {i:4d}: wanted {np.round(wanted * 1e6, 2).tolist()}; " + ", ".join(parts))
        q = res.q_next
    print(
        "  largest |moved − wanted|: "
        + ", ".join(f"{k} {v * 1e6:.3f} µm" for k, v in worst.items())
        + " (ours also keeps the RCM, the tip speed box and the posture task)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12_000)
    ap.add_argument(
        "--peers", action="store_true", help="also run mink's and pink's step alongside (the [bench] extra)"
    )
    ap.add_argument("--block", type=int, default=200, help="steps per block when alternating with --peers")
    ap.add_argument(
        "--fixtures", action="store_true", help="time the step with virtual fixtures on the irregular lesion's raster"
    )
    args = ap.parse_args()
    t = time.perf_counter()
    if args.fixtures:
        figures = measure_fixtures(args.steps)
        print(
            f"control step with virtual fixtures over {args.steps} steps of the irregular lesion's raster "
            f"({platform.python_version()}, {platform.machine()}; measured in {time.perf_counter() - t:.1f} s)"
        )
        print(f"{'stage':<62} {'median µs':>10} {'p99 µs':>10} {'max µs':>10}")
        for name, v in figures.items():
            print(_row(name, v, 62))
        return
    figures = measure(args.steps)
    print(
        f"control step latency over {args.steps} steps of the seed scenario ({platform.python_version()}, "
        f"{platform.machine()}; measured in {time.perf_counter() - t:.1f} s)"
    )
    print(f"{'stage':<58} {'median µs':>10} {'p99 µs':>10} {'max µs':>10}")
    for name, v in figures.items():
        print(_row(name, v))
    if args.peers:
        peers(args.steps, args.block)


if __name__ == "__main__":
    main()
