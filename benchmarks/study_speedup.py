"""A sweep's wall time on 1 and 2 local workers: the command as a user runs it, repeated.

Runs ``workstation sweep STUDY --out TMP --workers N`` for N = 1, 2, 1, 2, … (alternating, so a
change of the machine's load meets both), timing the whole command (start-up, Ray's start and
stop, the tables). Prints per run: the wall time, Ray's start, the tasks' own time (the sum of
``task_s``: the part a second worker can halve), the load average before it and the CPUs the
sweep and everything else used meanwhile (on a shared machine a second worker helps only when
the other CPU is free); then each pair's speed-up (1-worker time / 2-worker time), their median,
and whether every run gave the same results (coverage per case). Before each pair, the floor: the
same chunk of reach work in one and in two plain forked processes (no Ray), what a second process
gains on the machine at that moment.
Run: ``python benchmarks/study_speedup.py [--study assets/studies/reach.toml] [--reps 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def cpu_stat() -> tuple[float, float]:
    """``(busy, steal)`` CPU seconds of the whole machine so far (all CPUs; /proc/stat; busy
    excludes idle, iowait and steal: the time the host ran something else on our vCPUs)."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    tck = os.sysconf("SC_CLK_TCK")
    return (sum(f[:8]) - f[3] - f[4] - f[7]) / tck, f[7] / tck


def _chunk_work(barrier: Any, n: int) -> float:
    """Seconds to check ``n`` times the first 48 voxels of the shipped study's hole_1 at 40 mm."""
    from workstation.core import DEFAULT_ANATOMY
    from workstation.kinematics import load_default
    from workstation.studies import load_study
    from workstation.studies.cases import reach_context
    from workstation.studies.reach import check_chunk, dock_entry

    study = load_study(ROOT / "assets" / "studies" / "reach.toml")
    ctx = reach_context(study, load_default())
    h = DEFAULT_ANATOMY.holes()[0]
    entry = dock_entry(load_default(), h.name, h.point_m, h.axis, 0.04)
    check_chunk(ctx, entry, 0, 4)  # the compiled step loaded before the clock starts
    barrier.wait()
    t0 = time.perf_counter()
    for _ in range(n):
        check_chunk(ctx, entry, 0, 48)
    return time.perf_counter() - t0


def floor(n: int = 4) -> float:
    """The machine's own gain from a second process now: the work of two plain processes (forked,
    no Ray) over one, per second of wall time (2.0 when the other CPU is free)."""
    import multiprocessing as mp

    fork = mp.get_context("fork")
    times: dict[int, list[float]] = {}
    for k in (1, 2):
        with fork.Manager() as mgr, fork.Pool(k) as pool:
            barrier = mgr.Barrier(k)
            times[k] = pool.starmap(_chunk_work, [(barrier, n)] * k)
    return 2 * times[1][0] / max(times[2])


class TreeCpu:
    """CPU seconds of a process and all its descendants (the sweep, Ray's daemons and workers),
    sampled from /proc every 0.2 s; a process keeps its last sample after it exits."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.last: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        tck = os.sysconf("SC_CLK_TCK")
        parent: dict[int, int] = {}
        cpu: dict[int, float] = {}
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parent[int(d.name)] = int(f[1])
            cpu[int(d.name)] = (int(f[11]) + int(f[12])) / tck
        for pid, c in cpu.items():
            p, hops = pid, 0
            while p not in (0, 1, self.pid) and hops < 50:
                p, hops = parent.get(p, 0), hops + 1
            if p == self.pid or pid == self.pid:
                self.last[pid] = max(self.last.get(pid, 0.0), c)

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self._sample()

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return sum(self.last.values())


def one_run(study: Path, workers: int, out: Path) -> dict[str, Any]:
    """Run the command once; its wall time [s] and what its outputs say."""
    import pyarrow.parquet as pq

    before = load()
    busy0, steal0 = cpu_stat()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation", "sweep", str(study), "--out", str(out), "--workers", str(workers)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    tree = TreeCpu(proc.pid)
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    ours = tree.stop()
    busy1, steal1 = cpu_stat()
    others = max(0.0, busy1 - busy0 - ours)
    if proc.returncode != 0:
        raise SystemExit(f"sweep failed ({proc.returncode}): {err.strip().splitlines()[-1:]}")
    summary = json.loads((out / "summary.json").read_text())
    rows = sorted(pq.read_table(out / "results.parquet").to_pylist(), key=lambda r: r["index"])
    key = "coverage" if summary["kind"] == "reach" else "tip_error_max_m"
    return {
        "workers": workers,
        "wall_s": wall,
        "ray_start_s": summary["ray_start_s"],
        "tasks_wall_s": summary["tasks_wall_s"],
        "tasks_s": sum(float(r.get("task_s") or r.get("run_s") or 0.0) for r in rows),
        "load": before,
        "our_cores": ours / wall,
        "other_cores": others / wall,
        "steal_cores": (steal1 - steal0) / wall,
        "result": [(r.get("hole") or r.get("case_name"), r.get("insertion_m"), r.get(key)) for r in rows],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", type=Path, default=ROOT / "assets" / "studies" / "reach.toml")
    ap.add_argument("--reps", type=int, default=3, help="pairs of runs (1 worker, then 2)")
    args = ap.parse_args()
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="study_speedup_") as tmp:
        for rep in range(args.reps):
            gain = floor()
            print(f"pair {rep + 1}: two plain processes do {gain:.2f}x the work of one (the machine's floor now)")
            for w in (1, 2):
                r = one_run(args.study, w, Path(tmp) / f"w{w}_r{rep}")
                r["rep"] = rep + 1
                runs.append(r)
                print(
                    f"run {rep + 1} workers {w}: {r['wall_s']:6.1f} s (Ray start {r['ray_start_s']:.1f} s, "
                    f"tasks {r['tasks_s']:.1f} s of work in {r['tasks_wall_s']:.1f} s), load before {r['load']}; "
                    "CPUs used by the sweep "
                    f"{r['our_cores']:.2f}, by others {r['other_cores']:.2f}, stolen {r['steal_cores']:.2f}",
                    flush=True,
                )
    pairs = [(a["wall_s"], b["wall_s"]) for a, b in zip(runs[::2], runs[1::2], strict=True)]
    ups = [one / two for one, two in pairs]
    task_ups = [a["tasks_wall_s"] / b["tasks_wall_s"] for a, b in zip(runs[::2], runs[1::2], strict=True)]
    same = all(r["result"] == runs[0]["result"] for r in runs)
    print(f"\nspeed-up of 2 workers over 1 (wall time of the command), per pair: {', '.join(f'{u:.2f}x' for u in ups)}")
    print(f"median {statistics.median(ups):.2f}x, min {min(ups):.2f}x, max {max(ups):.2f}x")
    print(f"of the tasks' phase alone (first task sent to last finished): {', '.join(f'{u:.2f}x' for u in task_ups)}")
    print(
        f"median wall: 1 worker {statistics.median(p[0] for p in pairs):.1f} s, 2 workers "
        f"{statistics.median(p[1] for p in pairs):.1f} s"
    )
    print(f"every run gave the same results: {same}")
    for hole, depth, value in runs[0]["result"]:
        print(f"  {hole} {'' if depth is None else f'{depth * 1000:g} mm'}: {value}")


if __name__ == "__main__":
    main()
