"""The workstation process and the control process watch each other with heartbeats.

A hung (SIGSTOP: the pipe open, the pid alive) workstation process gets the e-stop latched by the
control process within 0.5 s, one that runs but cannot beat (its GIL held) within 2 s, one that is
only slow for 1 s not at all; a hung control process shows as stalled with motion off, and when it
runs again it latches the e-stop before moving. Either latch stays until the holder resets it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import PARENT_BUSY_TIMEOUT_S, PARENT_TIMEOUT_S, ControlProcess

REPO = Path(__file__).resolve().parents[2]
A = "holder"

PARENT = """
import json, sys, time
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess


def report(p, since):
    snaps = [[s.seq, s.wall_s, s.estop, s.enabled, s.mode] for s in p.snapshots_since(since)]
    print(json.dumps(snaps), flush=True)


if __name__ == "__main__":
    p = ControlProcess(rate_hz=125.0, q0={q0!r})
    p.start()
    p.take_control("a")
    p.enable("a")
    print(p.pid, flush=True)
    for line in sys.stdin:  # one command a line; the test may SIGSTOP / SIGCONT us in between
        cmd, *arg = line.split()
        seq = p.snapshot().seq
        if cmd == "spin":  # keep the GIL for arg seconds: our threads, the heartbeat's too, cannot run
            sys.setswitchinterval(100.0)
            end = time.monotonic() + float(arg[0])
            while time.monotonic() < end:
                pass
            sys.setswitchinterval(0.005)
            time.sleep(0.2)
            report(p, seq)
        elif cmd == "report":
            time.sleep(0.3)
            report(p, int(arg[0]))
        elif cmd == "enable":
            try:
                p.enable("a")
                time.sleep(0.1)
                print(json.dumps(p.snapshot().enabled), flush=True)
            except ServiceError as exc:
                print(json.dumps(str(exc)), flush=True)
        elif cmd == "reset":
            p.reset_estop("a")
            print(json.dumps("reset"), flush=True)
    p.stop()
"""


@pytest.fixture(scope="module")
def q0() -> list[float]:
    return docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()


def test_a_hung_workstation_process_gets_the_estop_latched(q0: list[float], tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(PARENT.format(q0=q0)))
    parent = subprocess.Popen(
        [sys.executable, str(script)],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )

    def ask(line: str) -> Any:
        assert parent.stdin is not None and parent.stdout is not None
        parent.stdin.write(line + "\n")
        parent.stdin.flush()
        return json.loads(parent.stdout.readline())

    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        # A parent whose threads cannot run for 1 s (busy, starved) but which is not stopped: no latch.
        assert not any(s[2] for s in ask("spin 1.0")) and ask("enable") is True
        # SIGSTOP: the pipe stays open, the pid alive. Latched within 0.5 s, and it stays latched.
        seq = ask("report 0")[-1][0]
        t_stop = time.time()
        parent.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        parent.send_signal(signal.SIGCONT)
        os.kill(child, 0)  # the control process did not exit: it only latched
        snaps = ask(f"report {seq}")
        assert ask("enable") == "e-stop is latched: reset it first"
        assert ask("reset") == "reset" and ask("enable") is True
        # A parent that runs but whose heartbeat thread never gets the GIL: latched after 2 s.
        t_spin = time.time()
        spun = ask("spin 3.0")
        assert parent.stdin is not None
        parent.stdin.close()
        assert parent.wait(20) == 0
    finally:
        if parent.poll() is None:
            parent.send_signal(signal.SIGCONT)
            parent.kill()
    assert [s for s in snaps if s[1] < t_stop][-1][3]  # enabled when the parent stopped
    latched = next(s for s in snaps if s[2])
    assert PARENT_TIMEOUT_S - 0.06 <= latched[1] - t_stop <= 0.5, latched[1] - t_stop
    after = [s for s in snaps if s[0] >= latched[0]]
    assert all(s[2] and not s[3] and s[4] == "estop" for s in after)  # latched, past the SIGCONT
    assert after[-1][1] > t_stop + 1.0
    latched = next(s for s in spun if s[2])
    assert PARENT_BUSY_TIMEOUT_S - 0.06 <= latched[1] - t_spin <= PARENT_BUSY_TIMEOUT_S + 0.5, latched[1] - t_spin


@pytest.fixture
def moving(q0: list[float]) -> Iterator[ControlProcess]:
    p = ControlProcess(rate_hz=125.0, q0=q0)
    p.start()
    p.take_control(A)
    p.enable(A)
    p.set_target(A, np.asarray(p.snapshot().model_tip_m) + [0.0, 0.003, 0.0])
    wait_until(lambda: p.snapshot().mode == "tracking", 2, "motion")
    yield p
    p.stop()


def test_a_hung_control_process_shows_stalled_and_latches_the_estop_before_it_moves_again(
    moving: ControlProcess,
) -> None:
    proc = moving
    assert proc.pid is not None
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        stalled = wait_until(lambda: "stalled" in (s := proc.snapshot()).fault and s, 2, "the stall")
        assert stalled.mode == "fault" and not stalled.enabled  # never shown as enabled while hung
        time.sleep(0.1)
        last = proc.snapshots_since(0)[-1]
        assert last.enabled  # the loop was moving when it hung
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    wait_until(lambda: proc.snapshot().estop, 2, "the e-stop latched on resume")
    time.sleep(0.1)
    after = proc.snapshots_since(last.seq)
    moved = [s for s in after if s.enabled]
    assert len(moved) <= 1, [(s.seq, s.mode) for s in after[:5]]  # at most the period cut by the stop
    first_latched = next(i for i, s in enumerate(after) if s.estop)
    assert all(s.estop and not s.enabled for s in after[first_latched:])
    with pytest.raises(ServiceError, match="e-stop is latched"):
        proc.enable(A)
    assert "e-stop latched robot-side" in proc.snapshot().fault  # the drivers were stopped too
    proc.reset_estop(A)
    proc.enable(A)
    wait_until(lambda: proc.snapshot().fault == "", 0.5, "the fault cleared", state=lambda: proc.snapshot().fault)
