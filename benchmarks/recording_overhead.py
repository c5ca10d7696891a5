"""Recording overhead: control step p99 with and without recording at 500 Hz, and a 60 s demo's size.

One ``ControlProcess`` (the loop in its own process, as ``workstation serve`` runs it) at
``--rate`` Hz runs the seed lesion path over and over (motion enabled,
a step every period), with the workstation's viser server and scene thread running (as in
``workstation serve``: the baseline includes them). The run alternates phases of ``--phase``
seconds: A (not recording) and B (recording: ``RecordingManager`` with telemetry + scene, the
same objects the GUI's record button uses), ``--pairs`` times, A B A B ... The first
``--settle`` seconds of each phase are not counted (starting and stopping a recording, e.g. the
``.viser`` serialization at stop, is reported separately as the "stop" window).

Per phase: the controller step wall time ``step_us`` of every period (from the snapshots), its
median and p99; the loop period error p99. Reported: the median over pairs of p99(A) and
p99(B) and of the per-pair ratio p99(B) / p99(A) − 1 (target ≤ 5 %).

Then one continuous recording of ``--demo`` seconds (same load) gives the sizes of its MCAP and
``.viser`` (target: ≤ 50 MB together for 60 s).

The machine: 2 cores, shared with other engineers' jobs while this was measured, so expect
noise of several percent between identical phases; the A/B interleaving and medians over pairs
are there for that. Run from the checkout: ``python -m benchmarks.recording_overhead [--pairs 6]
[--phase 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from workstation.headless import SEED_SCENARIO, load_scenario
from workstation.recording import RecordingManager
from workstation.service import ControlPort, ControlProcess


class Collector:
    """Polls ``snapshots_since`` every 0.2 s (in every phase) and keeps (seq, t_s, step_us, period_s)."""

    def __init__(self, svc: ControlPort) -> None:
        self.svc = svc
        self.rows: list[tuple[int, float, float, float, str]] = []
        self._seq = svc.snapshot().seq
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            snaps = self.svc.snapshots_since(self._seq)
            for s in snaps:
                self.rows.append((s.seq, time.monotonic(), s.step_us, s.period_s, s.status))
            if snaps:
                self._seq = snaps[-1].seq

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """step_us and period_s of the snapshots collected in [t0, t1) (monotonic time of the poll)."""
        rows = [r for r in self.rows if t0 <= r[1] < t1 and r[4] != "none"]
        return np.array([r[2] for r in rows]), np.array([r[3] for r in rows])


def keep_path_running(svc: ControlPort, stop: threading.Event) -> None:
    sc = load_scenario(SEED_SCENARIO)
    path = sc.path_array()
    while not stop.wait(0.1):
        if svc.snapshot().path_id == 0:
            svc.run_path("bench", path, sc.speed_m_s * 2, sc.closed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=500.0, help="loop rate [Hz]")
    ap.add_argument("--pairs", type=int, default=6, help="A/B pairs")
    ap.add_argument("--phase", type=float, default=5.0, help="seconds per phase")
    ap.add_argument("--settle", type=float, default=1.5, help="seconds not counted at the start of each phase")
    ap.add_argument("--demo", type=float, default=60.0, help="seconds of the size run (0: skip)")
    ap.add_argument("--no-scene", action="store_true", help="no viser server / scene (telemetry only)")
    args = ap.parse_args()

    import viser

    from workstation.scene import SceneViewer

    svc = ControlProcess(rate_hz=args.rate)
    svc.start()
    server = viewer = None
    if not args.no_scene:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        viewer = SceneViewer(server, svc, scene_hz=30.0, lesion_path=load_scenario(SEED_SCENARIO).lesion_path())
        viewer.start()
    root = Path(tempfile.mkdtemp(prefix="sdm-bench-rec-"))
    mgr = RecordingManager(svc, root, scene_server=server)
    svc.take_control("bench")
    svc.enable("bench")
    stop = threading.Event()
    feeder = threading.Thread(target=keep_path_running, args=(svc, stop), daemon=True)
    feeder.start()
    col = Collector(svc)
    col.start()
    time.sleep(2.0)

    res: list[dict[str, Any]] = []
    stops: list[np.ndarray] = []
    for k in range(args.pairs):
        pair: dict[str, Any] = {}
        for phase in ("A", "B"):
            if phase == "B":
                mgr.start("bench")
            t0 = time.monotonic()
            time.sleep(args.phase)
            t1 = time.monotonic()
            if phase == "B":
                ts = time.monotonic()
                info = mgr.stop_active()
                assert info is not None
                pair["gaps"] = info.gaps
                pair["cpu_ms_per_s"] = info.recorder_cpu_s / info.duration_s * 1e3
                time.sleep(args.settle)
                stops.append(col.window(ts, time.monotonic())[0])
            time.sleep(0.3)  # the collector's last poll of the window
            step, period = col.window(t0 + args.settle, t1)
            pair[phase] = {
                "n": len(step),
                "median": float(np.median(step)),
                "p99": float(np.percentile(step, 99)),
                "period_err_p99_ms": float(np.percentile(np.abs(period - 1 / args.rate), 99) * 1e3),
            }
        res.append(pair)
        a, b = pair["A"], pair["B"]
        print(
            f"pair {k + 1}: step p99 A {a['p99']:6.0f} µs  B {b['p99']:6.0f} µs  ({b['p99'] / a['p99'] - 1:+.1%}); "
            f"median A {a['median']:4.0f}  B {b['median']:4.0f} µs; period err p99 A {a['period_err_p99_ms']:.2f} "
            f"B {b['period_err_p99_ms']:.2f} ms; n {a['n']}/{b['n']}; recorder gaps {pair['gaps']}",
            flush=True,
        )

    p99a = np.array([p["A"]["p99"] for p in res])
    p99b = np.array([p["B"]["p99"] for p in res])
    meda = np.array([p["A"]["median"] for p in res])
    medb = np.array([p["B"]["median"] for p in res])
    ratio = p99b / p99a - 1
    st = np.concatenate(stops) if stops else np.array([0.0])
    print()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared, noisy)")
    print(f"loop {args.rate:g} Hz, scene {'on' if server else 'off'}, {args.pairs} A/B pairs of {args.phase:g} s")
    print("| | not recording (A) | recording (B) | B vs A |")
    print("|---|---|---|---|")
    print(
        f"| step p99, median over pairs | {np.median(p99a):.0f} µs | {np.median(p99b):.0f} µs | "
        f"{np.median(ratio):+.1%} (per pair: {', '.join(f'{r:+.0%}' for r in ratio)}) |"
    )
    print(
        f"| step median, median over pairs | {np.median(meda):.0f} µs | {np.median(medb):.0f} µs | "
        f"{np.median(medb / meda - 1):+.1%} |"
    )
    print(f"| step p99 in the {args.settle:g} s after stop (serializing) | | {np.percentile(st, 99):.0f} µs | |")
    print(f"| recorder gaps (missed periods) | | {sum(p['gaps'] for p in res)} | |")
    cpu = np.median([p["cpu_ms_per_s"] for p in res])
    print(f"| telemetry recorder thread CPU | | {cpu:.0f} ms per s ({cpu / 10:.1f} % of a core) | |")

    if args.demo > 0:
        info0 = mgr.start("bench-demo")
        time.sleep(args.demo)
        info = mgr.stop_active()
        assert info is not None
        total = info.mcap_bytes + info.viser_bytes
        print()
        print(
            f"{args.demo:g} s demo {info0.id}: {info.frames} periods, MCAP {info.mcap_bytes / 1e6:.1f} MB + .viser "
            f"{info.viser_bytes / 1e6:.1f} MB = {total / 1e6:.1f} MB (target ≤ 50 MB); gaps {info.gaps}"
        )

    stop.set()
    col.stop()
    if viewer is not None:
        viewer.stop()
    svc.stop()
    if server is not None:
        server.stop()


if __name__ == "__main__":
    main()
