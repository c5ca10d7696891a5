"""The token: a token file that group or others may read is refused with one line (exit 2); a new
one is user-only; ``serve`` prints the page's address with the token only to a terminal (a pipe or
a log gets where the token is, never the token)."""

from __future__ import annotations

import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.net import free_port
from workstation.api.auth import ENV_TOKEN, ENV_TOKEN_FILE, TokenError, load_or_create_token

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "t0k3n-" + "a" * 40


def _env(token_file: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != ENV_TOKEN}
    env[ENV_TOKEN_FILE] = str(token_file)
    return env


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o660, 0o666])
def test_a_token_file_others_may_read_is_refused(tmp_path: Path, mode: int) -> None:
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(mode)
    with pytest.raises(TokenError, match=rf"may be read by group or others \(mode {mode:04o}\): chmod 600"):
        load_or_create_token({ENV_TOKEN_FILE: str(f)})
    f.chmod(0o600)
    assert load_or_create_token({ENV_TOKEN_FILE: str(f)}).token == TOKEN
    f.chmod(0o400)
    assert load_or_create_token({ENV_TOKEN_FILE: str(f)}).token == TOKEN


def test_a_new_token_is_user_only(tmp_path: Path) -> None:
    f = tmp_path / "cfg" / "token"
    src = load_or_create_token({ENV_TOKEN_FILE: str(f)})
    assert src.created and f.read_text().strip() == src.token and len(src.token) >= 40
    assert (f.stat().st_mode & 0o777) == 0o600 and (f.parent.stat().st_mode & 0o777) == 0o700


def test_serve_refuses_a_readable_token_file_with_one_line(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(0o644)
    r = subprocess.run(
        [sys.executable, "-m", "workstation", "serve", "--port", str(free_port()), "--api-port", "0"],
        cwd=ROOT,
        env=_env(f),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip().splitlines() == [
        f"error: token: the token file {f} may be read by group or others (mode 0644): chmod 600 {f}"
    ]
    assert TOKEN not in r.stdout + r.stderr


def test_serve_prints_the_token_only_to_a_terminal(tmp_path: Path) -> None:
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(0o600)
    port = free_port()
    main, child = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "workstation", "serve", "--port", str(port), "--api-port", "0", "--idle-poll", "off"],
        cwd=ROOT,
        env=_env(f),
        stdin=subprocess.DEVNULL,
        stdout=child,
        stderr=subprocess.PIPE,
    )
    os.close(child)
    out = b""
    try:
        t_end = time.monotonic() + 90
        while b"ready" not in out and time.monotonic() < t_end and proc.poll() is None:
            if select.select([main], [], [], 0.5)[0]:
                try:
                    out += os.read(main, 4096)
                except OSError:
                    break
        text = out.decode(errors="replace")
        assert f"open http://127.0.0.1:{port}/?token={TOKEN} " in text, text
        assert f"token: from {f}" in text
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        os.close(main)
