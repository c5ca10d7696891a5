"""Both protocol-level peers as subprocesses, and a hardware config pointing at them (for the
service-level hardware tests)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

from tests.support.wait import wait_until

ROOT = Path(__file__).resolve().parents[2]
T = TypeVar("T")


class Peer:
    """``python -m workstation peers ...`` until ``close``; ``ready`` once its ready line is seen."""

    def __init__(self, args: Sequence[str], ready: str) -> None:
        cmd = [sys.executable, "-m", "workstation", "peers", *args]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        wait_until(lambda: any(ready in ln for ln in self.lines) or self.proc.poll() is not None, 30.0, "the peer")
        if self.proc.poll() is not None:
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise AssertionError(f"peer {args[0]} exited: {err}")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        for s in (self.proc.stdout, self.proc.stderr):
            if s is not None:
                s.close()


def ur_peer(host: str, q0: Sequence[float], controller: str = "e-series") -> Peer:
    q = ",".join(f"{v:.12g}" for v in q0)
    return Peer(["ur", "--host", host, "--controller", controller, "--q0", q], "ready")


def ur_stats(host: str) -> dict[str, object]:
    """The UR peer's counters (peer-only dashboard command ``peer stats``)."""
    import json

    with socket.create_connection((host, 29999), timeout=5) as dash:
        f = dash.makefile("rwb")
        f.readline()  # welcome line
        f.write(b"peer stats\n")
        f.flush()
        return dict(json.loads(f.readline()))


def cable_peer(group: str, port: int, node_id: int = 7) -> Peer:
    args = ["cable", "--interface", "udp_multicast", "--channel", group, "--port", str(port)]
    return Peer([*args, "--node-id", str(node_id), "--duration", "300"], "ready")


def unique_endpoints(k: int) -> tuple[str, str, int]:
    """A loopback address for the UR peer and a multicast group + UDP port for the cable bus,
    distinct per test process and call ``k``."""
    n = (os.getpid() % 50) * 4 + k
    return f"127.0.{10 + n // 250}.{2 + n % 250}", f"239.75.{os.getpid() % 200 + 20}.{k + 1}", 30000 + n * 7 % 9000


def hardware_toml(host: str, group: str, port: int, node_id: int = 7, arm: str = "", cable: str = "") -> str:
    """A config for both peers on the shipped defaults: only the addresses, the bus, the four
    required cable scaling factors and the drive's profile speed are set. ``arm`` and ``cable``
    add lines to their tables (a test overrides only what it is about, and says why)."""
    return f"""
[arm]
host = "{host}"
{arm}

[cable]
interface = "udp_multicast"
channel = "{group}"
port = {port}
node_id = {node_id}
encoder_counts_per_rev = 512
quadrature = 4
gear_ratio = 24
lead_m_per_rev = 0.001
max_speed_m_s = 0.02  # the drive's profile speed above the controller's cable limit (0.01 m/s): the QP's cable
                      # targets are followed, not rate-limited by the drive (as docker/hardware-ursim.toml)
{cable}
"""
