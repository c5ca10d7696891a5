"""The UR peer as a subprocess on its own loopback address, and the ``ur_peers`` fixture that starts them.

ur_rtde's constructors hold the GIL while they handshake, so the peer cannot run in the test
process. Ports 30004/29999/30003 are fixed: every peer gets its own address 127.0.51.N (all of
127.0.0.0/8 is loopback), picked by trying to bind the three ports first.
"""

from __future__ import annotations

import itertools
import json
import select
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
PORTS = (30004, 29999, 30003)
START_TIMEOUT_S = 10.0


_NEXT = itertools.count()


def free_loopback(exclude: set[str]) -> str:
    """A loopback address where none of the UR ports is bound, a new one each call (round the
    254): a ur_rtde call of an earlier test that is still stuck on its dead controller reconnects
    when that controller's sockets go, and must not find the next test's peer at the address."""
    start = next(_NEXT)
    for k in range(254):
        host = f"127.0.51.{1 + (start + k) % 254}"
        if host in exclude:
            continue
        socks = []
        try:
            for port in PORTS:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind((host, port))
            return host
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free loopback address for a UR peer")


@dataclass
class Peer:
    """A running ``workstation peers ur`` subprocess."""

    host: str
    proc: subprocess.Popen[bytes]

    def dashboard(self, cmd: str, timeout_s: float = 3.0) -> str:
        """Send one dashboard command and return the reply line."""
        with socket.create_connection((self.host, 29999), timeout=timeout_s) as s:
            f = s.makefile("rwb")
            f.readline()  # welcome
            f.write(cmd.encode() + b"\n")
            f.flush()
            return f.readline().decode().strip()

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = json.loads(self.dashboard("peer stats"))
        return out

    def dump(self, path: Path) -> dict[str, Any]:
        reply = self.dashboard(f"peer dump {path}")
        assert reply == f"dumped {path}", reply
        out: dict[str, Any] = json.loads(path.read_text())
        return out

    def kill(self) -> None:
        """SIGKILL and reap (the kernel has closed its sockets when this returns)."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def start_peer(host: str, *args: str) -> Peer:
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation", "peers", "ur", "--host", host, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
    line = proc.stdout.readline().decode() if ready else ""
    if not line.startswith("ready"):
        proc.kill()
        proc.wait(timeout=10)
        raise RuntimeError(f"UR peer on {host} did not start within {START_TIMEOUT_S} s: {line!r}")
    return Peer(host, proc)


@pytest.fixture
def ur_peers() -> Iterator[Any]:
    """A factory ``start(*args, host=None) -> Peer``; every peer it started is killed at teardown."""
    peers: list[Peer] = []

    def start(*args: str, host: str | None = None) -> Peer:
        peer = start_peer(host or free_loopback({p.host for p in peers if p.proc.poll() is None}), *args)
        peers.append(peer)
        return peer

    yield start
    for p in peers:
        p.kill()
