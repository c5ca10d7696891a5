"""servoJ streaming against the UR peer: loop period error, missed commands, how closely the peer follows.

Starts ``workstation peers ur`` (a subprocess on a free loopback address, e-Series at 500 Hz or
CB3 at 125 Hz), connects ``UrRtdeArm`` and streams a smooth joint trajectory (every joint
``q0 + A·sin(2π f t)``) with ``command()`` once per period for ``--seconds``. The streaming loop
runs under SCHED_FIFO when the OS allows it (``--no-fifo`` to compare), ur_rtde's receive threads
too. Prints:

- client: period error |t_k − t_(k−1) − T| median / p99 / max [ms], lateness against the
  absolute deadline, the share of missed periods (a period with no command: an interval > 1.5 T),
  and the cost of ``command()`` [µs];
- peer: servoJ packages received vs sent, the gaps it saw (inter-arrival > 1.5 T) and the
  periods they skipped, the largest inter-arrival, its own late ticks;
- following: for each command, the time from its arrival (and from its send) until the peer's
  joints are at it, in periods (the peer applies the newest target at each tick); per peer tick,
  how many commands its joints are behind the newest one sent; commands never applied.

Targets: p99 period error ≤ 0.5 ms, 0 missed commands seen by the peer, the peer's
trajectory within one period of the commanded one.
Run: ``python benchmarks/servoj_stream.py [--seconds 60] [--rate 500]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(Path(__file__).resolve().parent))
import host_steal  # noqa: E402  (benchmarks/host_steal.py)

from workstation.core import (  # noqa: E402
    IDLE_POLL_CHOICES,
    IdlePoller,
    default_loop_cpu,
    pin_to_cpu,
    resolve_idle_poll,
    scheduled,
)
from workstation.hardware import LinkState, UrArmConfig, UrRtdeArm  # noqa: E402

Q0 = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
AMP_RAD = 0.2
FREQ_HZ = 0.5


def free_loopback() -> str:
    for n in range(1, 255):
        host = f"127.0.52.{n}"
        socks = []
        try:
            for port in (30004, 29999, 30003):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free loopback address")


def dashboard(host: str, cmd: str) -> str:
    with socket.create_connection((host, 29999), timeout=30) as s:
        f = s.makefile("rwb")
        f.readline()
        f.write(cmd.encode() + b"\n")
        f.flush()
        return f.readline().decode().strip()


def q_cmd(t: float | np.ndarray) -> np.ndarray:
    """Commanded joints at time t [s] after the start [rad]; shape (6,) or (N, 6)."""
    s = AMP_RAD * np.sin(2 * math.pi * FREQ_HZ * np.asarray(t))
    return Q0 + np.multiply.outer(s, np.linspace(1.0, 0.4, 6))


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="streaming time [s] (default 60)")
    ap.add_argument("--rate", type=int, choices=(125, 500), default=500, help="control rate [Hz] (default 500)")
    ap.add_argument("--no-fifo", action="store_true", help="do not try SCHED_FIFO for the streaming loop")
    ap.add_argument("--priority", type=int, default=30, help="SCHED_FIFO priority of the loop (default 30)")
    ap.add_argument(
        "--idle-poll",
        choices=IDLE_POLL_CHOICES,
        default="auto",
        help="pin the streaming loop to the last CPU and the peer to the first, each kept awake by a SCHED_IDLE "
        "poller (default auto: on inside a VM, as serve does)",
    )
    ap.add_argument("--save", default="", help="also write the peer's dump and the client's send times here (JSON)")
    args = ap.parse_args()
    args.idle_poll = resolve_idle_poll(args.idle_poll, args.rate)
    period = 1.0 / args.rate
    n = int(round(args.seconds * args.rate))
    host = free_loopback()
    controller = "e-series" if args.rate == 500 else "cb3"
    loop_cpu = default_loop_cpu()
    peer = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workstation",
            "peers",
            "ur",
            "--host",
            host,
            "--controller",
            controller,
            "--q0",
            ",".join(map(str, Q0)),
            "--max-trajectory",
            str(2 * n + 10_000),
        ]
        + (["--idle-poll"] if args.idle_poll else []),
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    arm = None
    poller: IdlePoller | None = None
    try:
        assert peer.stdout is not None
        ready, _, _ = select.select([peer.stdout], [], [], 10.0)
        line = peer.stdout.readline().decode().strip() if ready else ""
        if not line.startswith("ready"):
            print(f"peer did not start: {line!r}", file=sys.stderr)
            return 1
        if args.idle_poll:
            pin_to_cpu(loop_cpu)  # before ur_rtde starts its threads: they inherit it
            poller = IdlePoller(loop_cpu)
            poller.start()
        rt = 0 if args.no_fifo else 10
        # staleness is counted here, not acted on: the loosest lost bound (0.1 s)
        arm = UrRtdeArm(UrArmConfig(host=host, rate_hz=args.rate, rt_priority=rt, lost_after_s=0.1))
        arm.connect()
        st = arm.state()
        if st.link != LinkState.READY:
            print(f"connect failed: {st.fault}", file=sys.stderr)
            return 1
        dashboard(host, "peer reset stats")
        fifo = contextlib.ExitStack()
        fifo_granted = fifo.enter_context(scheduled(os.SCHED_FIFO, None if args.no_fifo else args.priority))
        sent = np.empty(n)
        cost = np.empty(n)
        age = np.empty(n)
        faults = 0
        steal = host_steal.StealMeter().start()
        t0 = time.monotonic()
        deadline = t0
        for k in range(n):
            now = time.monotonic()
            if deadline - now > 0:
                time.sleep(deadline - now)
            t = time.monotonic()
            s = arm.state()
            age[k] = t - s.stamp_s
            if s.link == LinkState.FAULT:
                faults += 1
                print(f"FAULT at {t - t0:.3f} s: {s.fault}", file=sys.stderr)
                n = k
                break
            q = q_cmd(k * period)
            a = time.perf_counter()
            arm.command(q)
            cost[k] = time.perf_counter() - a
            sent[k] = t
            deadline = t0 + (k + 1) * period
        steal.stop()
        fifo.close()
        arm.hold()
        time.sleep(0.05)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "peer.json"
            reply = dashboard(host, f"peer dump {path}")
            if reply != f"dumped {path}":
                print(f"peer dump failed: {reply}", file=sys.stderr)
                return 1
            d = json.loads(path.read_text())
        if args.save:
            d["client_sent"] = sent[:n].tolist()
            d["client_age"] = age[:n].tolist()
            d["client_t0"] = t0
            Path(args.save).write_text(json.dumps(d))
    finally:
        if arm is not None:
            arm.close()
        if poller is not None:
            poller.stop()
        peer.terminate()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
            peer.wait()

    if n < 2:
        stops = {k: d.get(k) for k in ("watchdog_stops", "protective_stops", "watchdog_hz")}
        print(f"the stream ended after {n} command(s); the peer's stops: {stops}", file=sys.stderr)
        return 1
    sent, cost, age = sent[:n], cost[:n], age[:n]
    iv = np.diff(sent)
    err_ms = np.abs(iv - period) * 1e3
    late_ms = (sent - (t0 + np.arange(n) * period)) * 1e3
    missed = int(np.sum(iv > 1.5 * period))
    print(
        f"servoJ streaming against the UR peer ({controller}, {args.rate} Hz, {n} commands, {n * period:.1f} s"
        f"{', idle-poll' if args.idle_poll else ''})"
    )
    print(f"  machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end (shared, noisy)")
    print(f"  host steal while streaming (/proc/stat): {steal.summary()}")
    print(
        f"  SCHED_FIFO: loop {'yes' if fifo_granted else 'no'}"
        f" (priority {args.priority}), ur_rtde receive threads {'yes' if arm and arm.rt_active else 'no'},"
        f" peer tick {'yes' if d.get('tick_sched_fifo') else 'no'}"
    )
    print("client")
    print(
        f"  period error |Δt − T| [ms]: median {np.median(err_ms):.3f}  p99 {pct(err_ms, 99):.3f}"
        f"  max {err_ms.max():.3f}   (target p99 ≤ 0.5)"
    )
    print(
        f"  lateness vs deadline [ms]: median {np.median(late_ms):.3f}  p99 {pct(late_ms, 99):.3f}"
        f"  max {late_ms.max():.3f}"
    )
    print(f"  missed periods (interval > 1.5 T): {missed} of {n - 1} ({100 * missed / max(1, n - 1):.3f} %)")
    print(
        f"  command() cost [µs]: median {np.median(cost) * 1e6:.1f}  p99 {pct(cost, 99) * 1e6:.1f}"
        f"  max {cost.max() * 1e6:.1f}   faults during the run: {faults}"
    )
    stale = int(np.sum(age > 2 * period))
    print(
        f"  state age at each iteration [ms]: median {np.median(age) * 1e3:.2f}  max {age.max() * 1e3:.2f};"
        f" older than 2 periods (late) at {stale} of {n}"
    )
    print("peer")
    nodelay = arm.nodelay_sockets if arm else 0
    print(f"  servoJ packages received: {d['servoj_packets']} of {n} sent; TCP_NODELAY on {nodelay} sockets")
    print(
        f"  gaps (inter-arrival > 1.5 T): {d['gaps']}, periods skipped {d['missed_periods']}"
        f", largest inter-arrival {d['max_interarrival_s'] * 1e3:.3f} ms   (target 0)"
    )
    print(f"  its own late ticks (> 1 period): {d['late_ticks']}, worst {d['max_tick_late_s'] * 1e3:.3f} ms")
    # following: seq k = the k-th servoJ package = the k-th command sent
    arrivals = np.array([p["t"] for p in d["servoj"]])
    t_end = sent[-1] + period
    rows = [r for r in d["trajectory"] if r["seq"] >= 0 and r["t"] <= t_end]
    tick_t = np.array([r["t"] for r in rows])
    tick_seq = np.array([r["seq"] for r in rows])
    tick_q = np.array([r["q"] for r in rows])
    m = min(len(arrivals), n)
    reach_idx = np.searchsorted(tick_seq, np.arange(m), side="left")  # first tick at (or past) command k
    ok = reach_idx < len(tick_t)
    reached_t = tick_t[reach_idx[ok]]
    after_arrival = (reached_t - arrivals[:m][ok]) / period
    after_send = (reached_t - sent[:m][ok]) / period
    transport_ms = (arrivals[:m] - sent[:m]) * 1e3
    target_err = float(np.max(np.abs(tick_q - q_cmd(tick_seq * period)))) if rows else float("nan")
    # the commanded trajectory at the tick's instant: command k was sent at sent[k]
    k_now = np.clip(np.searchsorted(sent, tick_t, side="right") - 1, 0, n - 1)
    lag_cmds = k_now - tick_seq  # how many commands the peer's joints are behind the newest one sent
    print("following")
    print(
        f"  arrival → joints at the target [periods]: median {np.median(after_arrival):.2f}"
        f"  p99 {pct(after_arrival, 99):.2f}  max {after_arrival.max():.2f}   (target ≤ 1;"
        f" {int(np.sum(after_arrival > 1))} over)"
    )
    print(
        f"  send → joints at the target [periods]: median {np.median(after_send):.2f}  p99 {pct(after_send, 99):.2f}"
        f"  max {after_send.max():.2f}   (adds transport and the fixed phase between the two 500 Hz clocks)"
    )
    print(f"  send → arrival at the peer [ms]: median {np.median(transport_ms):.3f}  max {transport_ms.max():.3f}")
    print(
        f"  peer joints behind the newest command sent, per tick [commands]: median {np.median(lag_cmds):.0f}"
        f"  p99 {pct(lag_cmds, 99):.0f}  max {lag_cmds.max()}"
    )
    print(
        f"  |q_peer − its target| max {target_err:.2e} rad; commands never applied: superseded"
        f" {d['servoj_superseded']}, unseen {d['servoj_unseen']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
