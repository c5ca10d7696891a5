"""REST load against a running workstation: ≤ 100 GET /state + 20 PUT /target per second.

Either against a running ``workstation serve`` (a second process, loopback):

    WORKSTATION_TOKEN=... python benchmarks/api_load.py --url http://127.0.0.1:8000 [--seconds 60]

or self-hosted (``--host-workstation [--rate 500]``): this process starts the workstation
(``start_workstation``: control loop in its own process, scene, API) and runs the load from a
second process; it then also drains every loop period from the control process's ring and
prints the period error median / p99 / max and the share of missed periods (T_k > 1.5 T).

Takes the lease, enables, and for ``--seconds`` (bounded loop) sends 100 GET /state and 20
PUT /target (targets ±1 mm around the start tip) per second on one keep-alive connection;
releases the lease at the end. Prints REST latency p50/p99/max per route [ms] and the control
loop's period stats (mean and max over each last second, from /state) during the run [ms].
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from workstation.api import load_or_create_token  # noqa: E402
from workstation.core import IDLE_POLL_CHOICES  # noqa: E402


class Conn:
    """One keep-alive HTTP/1.1 connection to ``/api/v1``."""

    def __init__(self, url: str, token: str) -> None:
        u = urlparse(url)
        self.conn = http.client.HTTPConnection(u.hostname or "127.0.0.1", u.port or 8000, timeout=10)
        self.headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json", "X-Client-Id": "load"}

    def call(self, method: str, path: str, body: Any = None) -> tuple[int, Any, float]:
        """(status, parsed body, latency [s])."""
        data = None if body is None else json.dumps(body)
        t0 = time.perf_counter()
        self.conn.request(method, "/api/v1" + path, body=data, headers=self.headers)
        resp = self.conn.getresponse()
        raw = resp.read()
        dt = time.perf_counter() - t0
        return resp.status, json.loads(raw), dt


def _ms(a: list[float]) -> str:
    x = np.asarray(a) * 1e3
    return f"{np.median(x):7.2f} {np.percentile(x, 99):7.2f} {x.max():7.2f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default=os.environ.get("WORKSTATION_URL", "http://127.0.0.1:8000"))
    p.add_argument("--host-workstation", action="store_true", help="start the workstation here; load from a child")
    p.add_argument("--rate", type=float, default=500.0, help="loop rate with --host-workstation [Hz]")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--state-hz", type=float, default=100.0)
    p.add_argument("--target-hz", type=float, default=20.0)
    p.add_argument(
        "--no-rt", action="store_true", help="experiment with --host-workstation: scene and API at normal scheduling"
    )
    p.add_argument(
        "--idle-poll",
        choices=IDLE_POLL_CHOICES,
        default="auto",
        help="with --host-workstation: keep the loop's CPU from idling, as serve does (default auto: on in a VM)",
    )
    args = p.parse_args(argv)
    if not (math.isfinite(args.seconds) and 0 < args.seconds <= 3600):
        raise SystemExit("--seconds must be in (0, 3600]")
    if args.host_workstation:
        return _host(args)
    c = Conn(args.url, load_or_create_token().token)
    for method, path in (("POST", "/control"), ("POST", "/estop/reset"), ("POST", "/enable")):
        status, body, _ = c.call(method, path)
        if status != 200:
            raise SystemExit(f"{method} {path}: {status} {body}")
        if path == "/control":
            c.headers["X-Lease-Id"] = body["lease_id"]  # the holder's commands carry it
    _, s0, _ = c.call("GET", "/state")
    tip0 = np.asarray(s0["model_tip_m"])
    axis = np.asarray(s0["entry_axis"])
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    lat: dict[str, list[float]] = {"GET /state": [], "PUT /target": []}
    periods_mean, periods_max, errors = [], [], 0
    per_s = args.state_hz + args.target_hz
    every_target = max(1, round(per_s / args.target_hz))
    n_total = int(args.seconds * per_s)
    t0 = time.perf_counter()
    try:
        for k in range(n_total):  # bounded
            due = t0 + k / per_s
            wait = due - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            if k % every_target == 0:
                goal = tip0 + 0.001 * math.sin(0.5 * k / per_s) * side
                status, _, dt = c.call("PUT", "/target", {"position_m": goal.tolist()})
                lat["PUT /target"].append(dt)
            else:
                status, s, dt = c.call("GET", "/state")
                lat["GET /state"].append(dt)
                if k % int(per_s) == 1:
                    periods_mean.append(s["period_mean_s"])
                    periods_max.append(s["period_max_s"])
            errors += status != 200
    finally:
        c.call("DELETE", "/control")
    wall = time.perf_counter() - t0
    print(f"{n_total} requests in {wall:.1f} s ({n_total / wall:.1f}/s), non-200: {errors}")
    print(f"{'route':<12} {'n':>6} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7}")
    for name, v in lat.items():
        print(f"{name:<12} {len(v):6d} {_ms(v)}")
    print(f"{'all':<12} {sum(len(v) for v in lat.values()):6d} {_ms(lat['GET /state'] + lat['PUT /target'])}")
    if periods_mean:
        pm = np.asarray(periods_mean) * 1e3
        px = np.asarray(periods_max) * 1e3
        print(
            f"control loop period (rate {s0['rate_hz']:g} Hz, nominal {1e3 / s0['rate_hz']:.2f} ms): "
            f"mean of 1-s means {pm.mean():.3f} ms, worst 1-s max {px.max():.3f} ms, "
            f"median 1-s max {np.median(px):.3f} ms"
        )
    return 0


def _host(args: argparse.Namespace) -> int:
    """Run the workstation here, the load in a child process; report the loop's every period."""
    import socket
    import subprocess
    import threading

    from workstation.app import start_workstation
    from workstation.app.serve import SERVER_RT_PRIORITY, raise_priority
    from workstation.core import resolve_idle_poll

    def free() -> int:
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            return int(sk.getsockname()[1])

    token = "bench-" + os.urandom(8).hex()
    priority = raise_priority()
    ws = start_workstation(
        port=free(),
        rate_hz=args.rate,
        api_port=free(),
        token=token,
        idle_poll=resolve_idle_poll(args.idle_poll, args.rate),
        server_rt_priority=None if args.no_rt else SERVER_RT_PRIORITY,
    )
    svc = ws.service
    periods: list[float] = []
    lost = [0]
    done = threading.Event()

    def drain() -> None:
        last = svc.snapshot().seq
        finished = False
        while not finished:
            finished = done.wait(0.5)
            new = svc.snapshots_since(last)
            if new:
                lost[0] += new[0].seq - last - 1
                periods.extend(x.period_s for x in new)
                last = new[-1].seq

    th = threading.Thread(target=drain, daemon=True)
    try:
        assert ws.api is not None
        th.start()
        cmd = [sys.executable, __file__, "--url", ws.api.url, "--seconds", str(args.seconds)]
        cmd += ["--state-hz", str(args.state_hz), "--target-hz", str(args.target_hz)]
        rc = subprocess.run(cmd, env={**os.environ, "WORKSTATION_TOKEN": token}, check=False).returncode
    finally:
        done.set()
        th.join(5)
        ws.close()
    T = 1.0 / args.rate
    per = np.asarray(periods[1:])
    err = np.abs(per - T) * 1e3
    print(
        f"control loop, every period during the run ({len(per)} periods at {args.rate:g} Hz, "
        f"{svc.scheduling}, workstation {ws.server_scheduling}, {priority}, {lost[0]} not drained): "
        "period error median "
        f"{np.median(err):.3f} ms, p99 {np.percentile(err, 99):.3f} ms, max {err.max():.2f} ms; "
        f"missed {np.mean(per > 1.5 * T) * 100:.3f} % ({int(np.sum(per > 1.5 * T))})"
    )
    return rc


if __name__ == "__main__":
    sys.exit(main())
