"""``workstation serve`` arguments, and a clean SIGINT shutdown of the real command."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from tests.service.pollers import pollers
from tests.support.net import free_port
from workstation.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def test_serve_defaults_and_options() -> None:
    a = build_parser().parse_args(["serve"])
    assert (a.host, a.port, a.rate) == ("127.0.0.1", 8080, 125.0)
    a = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9001", "--rate", "500"])
    assert (a.host, a.port, a.rate) == ("0.0.0.0", 9001, 500.0)
    assert (a.api_host, a.api_port, a.lease_timeout) == ("127.0.0.1", 8000, 5.0)
    a = build_parser().parse_args(["serve", "--api-host", "0.0.0.0", "--api-port", "9002", "--lease-timeout", "2"])
    assert (a.api_host, a.api_port, a.lease_timeout) == ("0.0.0.0", 9002, 2.0)
    assert (a.idle_poll, a.loop_cpu) == ("auto", None)
    a = build_parser().parse_args(["serve", "--idle-poll", "off", "--loop-cpu", "0"])
    assert (a.idle_poll, a.loop_cpu) == ("off", 0)


def _children(pid: int) -> list[int]:
    """The pids whose parent is ``pid``."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().split(") ")[-1].split()[1]) == pid:
                        out.append(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return out


def test_serve_refuses_a_cpu_it_cannot_use() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "workstation", "serve", "--loop-cpu", "4096", "--api-port", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stderr.startswith("error: --loop-cpu: loop CPU 4096"), r.stderr
    assert "Traceback" not in r.stderr


def test_serve_prints_the_url_and_exits_cleanly_on_sigint(tmp_path: Path) -> None:
    port = free_port()
    api_port = free_port()
    token_file = tmp_path / "cfg" / "token"
    env = {k: v for k, v in os.environ.items() if k != "WORKSTATION_TOKEN"}
    env["WORKSTATION_TOKEN_FILE"] = str(token_file)
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation", "serve", "--port", str(port), "--api-port", str(api_port)],
        cwd=ROOT,
        env=env,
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
            if "REST API:" in line:
                break
        text = "".join(lines)
        # plain serve (125 Hz) never keeps a CPU busy with the idle poller, not even in a VM
        assert "idle poller" not in text and "idle-poll" not in text, text
        assert "scene and API SCHED_RR 1" in text or "SCHED_RR refused" in text, text
        kids = _children(proc.pid)  # the control process (and a poller, were there one)
        assert kids and all(pollers(k) == [] for k in kids) and "taskset" not in text  # nothing pinned
        assert f"open http://127.0.0.1:{port}" in text and f"http://127.0.0.1:{api_port}/api/v1" in text
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as resp:
            assert resp.status == 200 and b"<html" in resp.read().lower()  # viser's page is served
        # the token was generated and stored user-only; stdout is a pipe here: it says where, never the token
        token = token_file.read_text().strip()
        assert (token_file.stat().st_mode & 0o777) == 0o600 and token not in text
        assert f"?token=<token> (the token is in {token_file})" in text, text
        with urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/v1/health", timeout=5) as resp:
            assert json.loads(resp.read())["scene_port"] == port
        req = urllib.request.Request(
            f"http://127.0.0.1:{api_port}/api/v1/state", headers={"Authorization": f"Bearer {token}"}
        )
        with urllib.request.urlopen(req, timeout=5) as resp:
            assert json.loads(resp.read())["holder"] is None
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "stopped." in out and "Traceback" not in out
    deadline = time.monotonic() + 5
    while any(os.path.exists(f"/proc/{k}") for k in kids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(os.path.exists(f"/proc/{k}") for k in kids)  # the control process went with it
