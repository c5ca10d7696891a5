"""Cost of ``CanopenCable.command()`` (median and p99 µs) on the virtual bus, against the CiA 402 peer.

Connects the driver to the peer, then calls ``command()`` ``--calls`` times at the control rate
(``--rate``, default 500 Hz: a sine over the cable range, as the loop streams; paced as the
control service paces its loop: sleep, then spin the last 0.3 ms) and times each call with
``time.perf_counter``. ``command()`` only clamps, scales and posts the target for the sender
thread, so this is the loop's cost; the sender's bus writes run beside it. A no-op call timed
right after each command shows the noise floor (GIL hand-offs and CPU contention on this machine). By default the peer
runs in this process on python-can's ``virtual`` bus, so its 1 kHz model thread competes for
the GIL too; ``--interface udp_multicast`` runs it as a subprocess instead (closer to a real
drive: only the driver's threads share the process).
Run: ``python benchmarks/cable_command.py [--calls N] [--rate HZ] [--mode csp|pp] [--interface virtual|udp_multicast]``.

The figure to compare with the budget of ``docs/architecture.md``: driver command + bookkeeping
≤ 40 µs, and the driver rule "command() never blocks beyond 0.2 ms".
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from workstation.hardware import CableConfig, CanopenCable, LinkState
from workstation.peers import CablePeer

ROOT = Path(__file__).resolve().parents[1]


def _noop(position_m: float) -> None:
    """The noise floor: a Python call that does nothing, timed the same way."""


def measure(n_calls: int, rate_hz: float, drv: CanopenCable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-call time of ``command()`` and of a no-op call right after it [µs], at ``rate_hz``, and
    whether the link was up (READY/MOVING) before the call (a FAULT link returns at once)."""
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    t, t0 = np.empty(n_calls), np.empty(n_calls)
    live = np.zeros(n_calls, dtype=bool)
    next_t = time.perf_counter()
    for k in range(n_calls):
        q = 0.0045 + 0.004 * math.sin(2 * math.pi * 0.5 * k * max(period, 0.002))
        live[k] = drv.state().link in (LinkState.READY, LinkState.MOVING)
        a = time.perf_counter()
        drv.command(q)
        b = time.perf_counter()
        _noop(q)
        t[k], t0[k] = b - a, time.perf_counter() - b
        if period:
            next_t += period
            rest = next_t - time.perf_counter() - 0.0003
            if rest > 0:
                time.sleep(rest)
            while time.perf_counter() < next_t:
                pass
    return t * 1e6, t0 * 1e6, live


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=10_000)
    p.add_argument("--rate", type=float, default=500.0, help="command rate [Hz]; 0 = back to back")
    p.add_argument("--mode", choices=["csp", "pp"], default="csp", help="drive offers CSP (default) or only PP")
    p.add_argument("--interface", choices=["virtual", "udp_multicast"], default="virtual")
    args = p.parse_args()
    channel, port = f"cable-bench-{time.monotonic_ns()}", None
    peer: CablePeer | None = None
    proc: subprocess.Popen[str] | None = None
    if args.interface == "virtual":
        peer = CablePeer("virtual", channel, 1, supports_csp=args.mode == "csp").start()
    else:
        channel, port = "239.74.199.1", 45000 + os.getpid() % 10000
        cmd = [sys.executable, "-m", "workstation", "peers", "cable", "--channel", channel, "--port", str(port)]
        cmd += ["--node-id", "1", "--duration", "120"] + (["--no-csp"] if args.mode == "pp" else [])
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        proc.stdout.readline()  # "cable peer ready ..."
    # The peer's scaling (required keys); the most tolerant link timeouts allowed: this measures
    # command(), not how busy the machine is.
    cfg = CableConfig(
        interface=args.interface,
        channel=channel,
        port=port,
        node_id=1,
        max_speed_m_s=0.02,
        encoder_counts_per_rev=512,
        quadrature=4,
        gear_ratio=24.0,
        lead_m_per_rev=0.001,
    )
    drv = CanopenCable(dataclasses.replace(cfg, status_timeout_s=1.0, heartbeat_timeout_s=1.0))
    try:
        drv.connect()
        st = drv.state()
        if st.link is not LinkState.READY:
            raise RuntimeError(f"driver not ready: {st.fault}")
        t_us, t0_us, live = measure(args.calls, args.rate, drv)
        time.sleep(0.05)
        st = drv.state()
    finally:
        drv.close()
        if peer is not None:
            peer.stop()
        if proc is not None:
            proc.terminate()
            proc.communicate(timeout=10)
    load = os.getloadavg()[0]
    print(
        f"python {platform.python_version()}, {args.interface}, mode {drv.mode}, {args.calls} calls at {args.rate:g} Hz"
    )
    print(
        f"{'':24s} {'median':>8s} {'p99':>8s} {'max':>8s}  [µs]   (load average {load:.1f} on {os.cpu_count()} cores)"
    )
    if not live.all():
        print(f"the link was down for {np.count_nonzero(~live)} of the calls: they are left out")
    for name, x in (("CanopenCable.command()", t_us[live]), ("no-op call (noise floor)", t0_us[live])):
        print(f"{name:24s} {np.median(x):8.2f} {np.percentile(x, 99):8.2f} {x.max():8.1f}")
    print(f"targets sent {drv.sent_targets}; link at the end: {st.link.value} {st.fault}")


if __name__ == "__main__":
    main()
