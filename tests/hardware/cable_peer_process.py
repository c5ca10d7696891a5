"""``python -m workstation peers cable`` as a subprocess on its own multicast group and port,
and a driver config pointing at it."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from tests.support.wait import wait_until
from workstation.hardware.cable_config import CableConfig

ROOT = Path(__file__).resolve().parents[2]
_n = itertools.count(1)

#: The scaling a cable config must state (no defaults): the lab's EPOS2 motor with a 1 mm lead.
SCALING: dict[str, object] = {
    "encoder_counts_per_rev": 512,
    "quadrature": 4,
    "gear_ratio": 24.0,
    "lead_m_per_rev": 0.001,
}


class PeerProcess:
    """``python -m workstation peers cable`` on its own multicast group and port."""

    def __init__(self, *extra: str, initial_position: int = 0) -> None:
        n = next(_n)
        self.group = f"239.74.{os.getpid() % 200 + 20}.{n}"
        self.port = 40000 + (os.getpid() * 13 + n) % 20000
        cmd = [sys.executable, "-m", "workstation", "peers", "cable", "--interface", "udp_multicast"]
        cmd += ["--channel", self.group, "--port", str(self.port), "--node-id", "7"]
        cmd += ["--initial-position", str(initial_position), "--duration", "60", *extra]  # 60 s: a safety net
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        wait_until(lambda: any("ready" in ln for ln in self.lines) or self.proc.poll() is not None, 20.0, "the peer")
        assert self.proc.poll() is None, f"peer exited: {self.proc.stderr.read() if self.proc.stderr else ''}"

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def config(self, **kw: object) -> CableConfig:
        settings: dict[str, object] = {"interface": "udp_multicast", "channel": self.group, "port": self.port}
        settings.update(SCALING)
        settings.update(node_id=7, max_speed_m_s=0.02, connect_timeout_s=3.0)
        settings.update(status_timeout_s=0.5, heartbeat_timeout_s=1.0)  # busy shared machines
        settings.update(kw)
        return CableConfig(**settings)  # type: ignore[arg-type]

    def summary(self) -> dict[str, object]:
        """Stop the peer with SIGTERM and return its JSON summary line."""
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        return json.loads(next(ln for ln in reversed(self.lines) if ln.startswith("{")))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
