"""``workstation serve`` arguments, and a clean SIGINT shutdown of the real command."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from workstation.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def test_serve_defaults_and_options() -> None:
    a = build_parser().parse_args(["serve"])
    assert (a.host, a.port, a.rate) == ("127.0.0.1", 8080, 125.0)
    a = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9001", "--rate", "500"])
    assert (a.host, a.port, a.rate) == ("0.0.0.0", 9001, 500.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_serve_prints_the_url_and_exits_cleanly_on_sigint() -> None:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation.cli", "serve", "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            line = proc.stdout.readline()
            lines.append(line)
            if "open http://" in line:
                break
        assert f"open http://127.0.0.1:{port}" in "".join(lines)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as resp:
            assert resp.status == 200 and b"<html" in resp.read().lower()  # viser's page is served
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "stopped." in out and "Traceback" not in out
