"""Late vs lost on the rig of issue 18: `serve --hardware` at 500 Hz on the shipped defaults,
both protocol peers, the lesion raster of examples/01_rest_raster.py looped for a while, one CPU hog.

    python benchmarks/link_soak.py [--seconds 60] [--hogs 1] [--rate 500]

Prints per run: faults seen (0 is the target), the late counts and largest gaps of both links
(``arm_late``, ``arm_gap_max_s``, ``cable_late``, ``cable_gap_max_s`` of the state), the largest
loop period, the raster laps done and the load average before and after (the machine is shared).
The config is the minimal one (addresses, bus, the four required cable factors): every other
key is the shipped default. Exit 1 if a fault was seen or no lap was done.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

from workstation.core import DEFAULT_ANATOMY  # noqa: E402
from workstation.service.docking import docked_q  # noqa: E402

CONFIG = """
[arm]
host = "{host}"
{arm}

[cable]
interface = "udp_multicast"
channel = "{group}"
port = {port}
node_id = 1
encoder_counts_per_rev = 512
quadrature = 4
gear_ratio = 24
lead_m_per_rev = 0.001
{cable}
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Api:
    def __init__(self, base: str, token: str) -> None:
        self.base, self.headers = base, {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}

    def __call__(self, method: str, path: str, body: Any = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=self.headers)
        with urllib.request.urlopen(req, timeout=30) as resp:
            return json.loads(resp.read() or b"null")


def spawn(args: list[str], ready: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """Start ``python -m workstation ARGS`` and wait for a line containing ``ready`` (60 s)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    lines: list[str] = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise SystemExit(f"{args[:2]} exited: {''.join(lines)}")
        lines.append(line)
        if ready in line:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
            return proc
    raise SystemExit(f"{args[:2]} not ready: {''.join(lines)}")


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def run(seconds: float, hogs: int, rate: float, k: int, arm: str = "", cable: str = "") -> bool:
    from importlib import import_module

    raster = import_module("01_rest_raster").raster_over_lesion()
    host, group, port = f"127.0.77.{2 + k}", f"239.77.{os.getpid() % 200 + 20}.{k + 1}", 31000 + k
    q0 = ",".join(f"{v:.12g}" for v in docked_q(DEFAULT_ANATOMY.lesion_hole)[:6])
    token = secrets.token_hex(16)
    load0 = os.getloadavg()
    procs: list[subprocess.Popen[str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "hw.toml"
        cfg.write_text(CONFIG.format(host=host, group=group, port=port, arm=arm, cable=cable))
        try:
            procs.append(spawn(["peers", "ur", "--host", host, "--q0", q0], "ready"))
            procs.append(spawn(["peers", "cable", "--interface", "udp_multicast", "--channel", group,
                                "--port", str(port), "--node-id", "1"], "ready"))  # fmt: skip
            api_port = free_port()
            env = {**os.environ, "WORKSTATION_TOKEN": token}
            serve = ["serve", "--hardware", str(cfg), "--rate", f"{rate:g}", "--idle-poll", "off"]
            procs.append(spawn([*serve, "--port", str(free_port()), "--api-port", str(api_port)], "REST API:", env))
            for _ in range(hogs):
                procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"], text=True))
            api = Api(f"http://127.0.0.1:{api_port}/api/v1", token)
            deadline = time.monotonic() + 20
            while (s := api("GET", "/state"))["arm_link"] != "ready" or s["cable_link"] != "ready" or s["fault"]:
                if time.monotonic() > deadline:
                    print(f"run {k + 1}: links not ready: {s['fault']}; arm gap max {s['arm_gap_max_s'] * 1e3:.1f} ms")
                    return False
                time.sleep(0.1)
            lease = api("POST", "/control")["lease_id"]
            api.headers["X-Lease-Id"] = lease
            beat = threading.Event()

            def heartbeats() -> None:  # the deadman: the holder speaks every 0.2 s
                while not beat.wait(0.2):
                    api("POST", "/control/heartbeat")

            threading.Thread(target=heartbeats, daemon=True).start()
            api("POST", "/enable")
            faults: list[str] = []
            laps, period_max, last, path = 0, 0.0, s, None
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                if path is None or api("GET", f"/paths/{path}")["state"] in ("done", "stopped"):
                    if path is not None:
                        laps += 1
                    if faults:
                        break
                    path = api("POST", "/paths", {"points_m": raster.tolist(), "speed_m_s": 0.005})["id"]
                last = api("GET", "/state")
                period_max = max(period_max, last["period_max_s"])
                if last["fault"] and (not faults or faults[-1] != last["fault"]):
                    faults.append(last["fault"])
                time.sleep(0.2)
            beat.set()
        finally:
            for p in reversed(procs):
                stop(p)
    load1 = os.getloadavg()
    print(
        f"run {k + 1}: {seconds:g} s at {rate:g} Hz, {hogs} hog(s): faults {len(faults)}"
        f"{' ' + repr(faults) if faults else ''}; laps done {laps}; "
        f"arm late {last['arm_late']}, largest gap {last['arm_gap_max_s'] * 1e3:.1f} ms; "
        f"cable late {last['cable_late']}, largest gap {last['cable_gap_max_s'] * 1e3:.1f} ms; "
        f"loop period max {period_max * 1e3:.2f} ms; load average {load0[0]:.1f} → {load1[0]:.1f}",
        flush=True,
    )
    return not faults and laps > 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--hogs", type=int, default=1)
    p.add_argument("--rate", type=float, default=500.0)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--arm", default="", help="extra [arm] lines, e.g. 'lost_after_s = 0.1' (default: none)")
    p.add_argument("--cable", default="", help="extra [cable] lines (default: none)")
    args = p.parse_args()
    ok = [run(args.seconds, args.hogs, args.rate, k, args.arm, args.cable) for k in range(args.runs)]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
