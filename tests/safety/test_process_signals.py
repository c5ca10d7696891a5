"""SIGTERM and SIGHUP stop every process we start like Ctrl-C: ``workstation serve`` (the signal to
its whole group, as ``systemctl stop`` and a closed terminal send it, during start-up too) exits
0 with nothing left running; on the protocol peers the arm got servoStop and stopScript and the cable
drive a halt; the peers themselves exit 0."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.hardware.peers import Peer, cable_peer, hardware_toml, unique_endpoints, ur_peer, ur_stats
from tests.support.net import free_port
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.hardware import cia402
from workstation.hardware.ur_protocol import CMD_SERVO_STOP, RUNTIME_STOPPED
from workstation.service.docking import docked_q

ROOT = Path(__file__).resolve().parents[2]
_ENDPOINTS = itertools.count(40)  # distinct from the other hardware tests' endpoints


def _descendants(pid: int) -> set[int]:
    """Pids of ``pid``'s children, grandchildren, ... (from /proc)."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(") ", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        parents.setdefault(ppid, []).append(int(entry))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(") ", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


class Serve:
    """``workstation serve`` in its own session (its own process group), its output collected."""

    def __init__(self, *args: str, env: dict[str, str] | None = None) -> None:
        cmd = [sys.executable, "-m", "workstation", "serve", "--port", str(free_port()), *args]
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env={**os.environ, **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def wait_ready(self) -> None:
        wait_until(lambda: "ready in" in self.text or self.proc.poll() is not None, 60, "the ready line")
        assert self.proc.poll() is None, self.text

    def stop(self, sig: int, group: bool = False) -> int:
        """Send ``sig`` (to the whole group if ``group``) and return the exit code."""
        if group:
            os.killpg(self.proc.pid, sig)
        else:
            self.proc.send_signal(sig)
        code = self.proc.wait(30)
        self._reader.join(5)
        return code

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def _stops_cleanly(serve: Serve, sig: int, group: bool) -> None:
    running = _descendants(serve.proc.pid)
    assert running, "the control process runs"
    code = serve.stop(sig, group)
    assert code == 0, serve.text
    assert "stopped." in serve.text and "Traceback" not in serve.text, serve.text
    wait_until(lambda: not any(_alive(p) for p in running), 5, "every process serve started to exit")


def test_serve_stops_cleanly_on_sighup_to_its_group() -> None:
    # SIGTERM to the group: the test on the peers below; to serve alone (kill PID): the same
    # handler as SIGINT's (tests/service/test_serve_cli.py)
    serve = Serve("--api-port", "0")
    try:
        serve.wait_ready()
        _stops_cleanly(serve, signal.SIGHUP, group=True)  # a closed terminal
        assert "shutting down" in serve.text
    finally:
        serve.close()


def test_serve_stops_cleanly_on_sigterm_during_start_up() -> None:
    serve = Serve("--api-port", "0")
    try:  # the control process exists (docking: seconds) but the workstation is not ready yet
        wait_until(lambda: _descendants(serve.proc.pid) or serve.proc.poll() is not None, 30, "the control process")
        assert "ready in" not in serve.text
        _stops_cleanly(serve, signal.SIGTERM, group=True)
        assert "ready in" not in serve.text
    finally:
        serve.close()


def _controlword(group: str, port: int, node_id: int = 7) -> int:
    """The cable drive's controlword (0x6040) as it last received it, read over SDO."""
    import canopen

    network = canopen.Network()
    network.connect(interface="udp_multicast", channel=group, port=port)
    try:
        node = network.add_node(node_id, str(cia402.eds_path()))
        node.sdo.RESPONSE_TIMEOUT = 1.0
        return int(node.sdo[cia402.CONTROLWORD].raw)
    finally:
        network.disconnect()


def test_serve_on_the_peers_holds_and_closes_the_drivers_on_sigterm_to_the_group(tmp_path: Path) -> None:
    host, group, port = unique_endpoints(next(_ENDPOINTS))
    ur: Peer | None = None
    cable: Peer | None = None
    serve: Serve | None = None
    try:
        ur = ur_peer(host, docked_q(DEFAULT_ANATOMY.lesion_hole)[:6])
        cable = cable_peer(group, port)
        cfg = tmp_path / "hardware.toml"
        cfg.write_text(hardware_toml(host, group, port))
        serve = Serve("--hardware", str(cfg), "--rate", "500", "--api-port", "0")
        serve.wait_ready()
        assert f"HARDWARE: {host}" in serve.text
        wait_until(lambda: ur_stats(host)["runtime_state"] != RUNTIME_STOPPED, 30, "the arm's program running")
        before = ur_stats(host)["commands"]
        assert isinstance(before, dict)
        assert not _controlword(group, port) & cia402.CW_HALT  # streaming, not halted
        _stops_cleanly(serve, signal.SIGTERM, group=True)  # systemctl stop: every process at once
        after = ur_stats(host)
        commands = after["commands"]
        assert isinstance(commands, dict)
        key = str(CMD_SERVO_STOP)
        assert commands.get(key, 0) > before.get(key, 0), (before, commands)  # servoStop
        assert after["runtime_state"] == RUNTIME_STOPPED  # stopScript: the program stopped
        assert _controlword(group, port) & cia402.CW_HALT  # the drive was told to halt
    finally:
        for part in (serve, ur, cable):
            if part is not None:
                part.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_the_peers_exit_cleanly_on_a_signal(sig: int) -> None:
    host, group, port = unique_endpoints(next(_ENDPOINTS))
    peers = [ur_peer(host, [0.0] * 6), cable_peer(group, port)]
    try:
        t0 = time.monotonic()
        for p in peers:
            p.signal(sig)
        for p in peers:
            assert p.proc.wait(10) == 0
        assert time.monotonic() - t0 < 10
    finally:
        for p in peers:
            p.close()
