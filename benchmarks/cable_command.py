"""Cost of ``CanopenCable.command()`` on the virtual bus (median and p99 µs), against the in-process peer.

Connects the driver to the CiA 402 peer on python-can's ``virtual`` bus, then calls
``command()`` ``--calls`` times at the control rate (``--rate``, default 500 Hz: a sine over the
cable range, as the loop streams; paced as the control service paces its loop: sleep, then spin
the last 0.3 ms) and times each call with ``time.perf_counter``. ``command()``
only clamps, scales and posts the target for the sender thread, so this is the loop's cost; the
sender's bus writes run beside it (their cost shows as the peer-side count of targets acted on).
Run: ``python benchmarks/cable_command.py [--calls N] [--rate HZ] [--mode csp|pp]``.

The figure to compare with the budget of ``docs/architecture.md``: driver command + bookkeeping
≤ 40 µs, and the driver rule "command() never blocks beyond 0.2 ms".
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from workstation.hardware.base import LinkState
from workstation.hardware.cable_canopen import CableConfig, CanopenCable
from workstation.peers.cable_peer import CablePeer


def measure(n_calls: int, rate_hz: float, mode: str) -> tuple[np.ndarray, CanopenCable, CablePeer]:
    channel = f"cable-bench-{time.monotonic_ns()}"
    peer = CablePeer("virtual", channel, 1, supports_csp=mode == "csp").start()
    drv = CanopenCable(CableConfig(interface="virtual", channel=channel, node_id=1, max_speed_m_s=0.02))
    drv.connect()
    st = drv.state()
    if st.link is not LinkState.READY:
        peer.stop()
        raise RuntimeError(f"driver not ready: {st.fault}")
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    t = np.empty(n_calls)
    next_t = time.perf_counter()
    for k in range(n_calls):
        q = 0.0045 + 0.004 * math.sin(2 * math.pi * 0.5 * k * max(period, 0.002))
        a = time.perf_counter()
        drv.command(q)
        t[k] = time.perf_counter() - a
        if period:  # paced like the control service: sleep, then spin the last 0.3 ms
            next_t += period
            rest = next_t - time.perf_counter() - 0.0003
            if rest > 0:
                time.sleep(rest)
            while time.perf_counter() < next_t:
                pass
    return t * 1e6, drv, peer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=10_000)
    p.add_argument("--rate", type=float, default=500.0, help="command rate [Hz]; 0 = back to back")
    p.add_argument("--mode", choices=["csp", "pp"], default="csp", help="drive offers CSP (default) or only PP")
    args = p.parse_args()
    t_us, drv, peer = measure(args.calls, args.rate, args.mode)
    try:
        time.sleep(0.05)
        st = drv.state()
        acted = peer.stats().targets_acted_on
    finally:
        drv.close()
        peer.stop()
    load = os.getloadavg()[0]
    print(
        f"python {platform.python_version()}, mode {drv.mode}, {args.calls} calls at {args.rate:g} Hz, load {load:.1f}"
    )
    print(f"{'':28s} {'median':>8s} {'p99':>8s} {'max':>8s}  [µs]")
    print(f"{'CanopenCable.command()':28s} {np.median(t_us):8.2f} {np.percentile(t_us, 99):8.2f} {t_us.max():8.1f}")
    print(f"targets sent {drv.sent_targets}, acted on by the peer {acted}, link {st.link.value} {st.fault}")


if __name__ == "__main__":
    main()
