"""The control service driving both protocol-level peers over real sockets and a real CAN
transport (python-can udp_multicast): a REST path followed with the RCM held and the simulation's
tip error; a killed arm peer, a cable drive fault and a protective stop each stop motion, show
the fault, refuse enabling, and recover on reset."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import signal
import threading
import time
import urllib.request
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.hardware.peers import Peer, cable_peer, hardware_toml, unique_endpoints, ur_peer, ur_stats
from tests.support.net import free_port
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.hardware.config import load_hardware_config
from workstation.service.control_service import ControlService
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess

RATE = 500.0
_RIGS = itertools.count()
A = "tester"


#: The REST path test compares the tip error with the simulation's: a stiff, short-lookahead servo
#: and a status every other period (the measured cable lags less), not the shipped defaults.
TRACKING = {
    "arm": "lookahead_time_s = 0.03\ngain = 1000",
    "cable": "tpdo_event_timer_ms = 4",
}


class Rig:
    def __init__(self, tmp: Path, k: int, arm: str = "", cable: str = "") -> None:
        self.host, self.group, self.port = unique_endpoints(k)
        self.q0 = docked_q(DEFAULT_ANATOMY.lesion_hole)
        self.ur: Peer | None = None
        self.cable: Peer | None = None
        self.svc: ControlProcess | None = None
        try:  # a failed start must not leave the peers running
            self.ur = ur_peer(self.host, self.q0[:6])
            self.cable = cable_peer(self.group, self.port)
            self.config_path = tmp / "hardware.toml"
            self.config_path.write_text(hardware_toml(self.host, self.group, self.port, arm=arm, cable=cable))
            self.svc = ControlProcess(rate_hz=RATE, hardware=load_hardware_config(self.config_path, RATE))
            self.svc.start()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for part in (self.svc, self.ur, self.cable):
            if part is not None:
                part.stop() if isinstance(part, ControlProcess) else part.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path, next(_RIGS))
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def tracking_rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path, next(_RIGS), **TRACKING)
    try:
        yield r
    finally:
        r.close()


def _links_ready(svc: ControlProcess) -> bool:
    s = svc.snapshot()
    return s.hardware and s.arm_link in ("ready", "moving") and s.cable_link in ("ready", "moving") and not s.fault


def _wait_ready(svc: ControlProcess) -> None:
    """Both links ready: a precondition, not the check. On a loaded machine the robot-side watchdog
    may stop the arm's program before the first command (the keep-alive starved); the operator's
    reset recovers that, so it is tried twice before the wait fails."""
    for _ in range(2):
        with contextlib.suppress(AssertionError):
            wait_until(lambda: _links_ready(svc) or bool(svc.snapshot().fault), 15, "both links ready or a fault")
        if _links_ready(svc):
            return
        warnings.warn(f"the links faulted at start, reset: {_seen(svc)}", stacklevel=2)
        svc.take_control("test-precondition")
        svc.reset_estop("test-precondition")
        svc.release_control("test-precondition")
    wait_until(lambda: _links_ready(svc), 15, "both links ready", state=lambda: _seen(svc))


def _start_moving(svc: ControlProcess, dx_m: float = 0.003) -> np.ndarray:
    _wait_ready(svc)
    svc.take_control(A)
    svc.enable(A)
    snap = svc.snapshot()
    side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
    target = np.asarray(snap.model_tip_m) + dx_m * side / np.linalg.norm(side)
    svc.set_target(A, target)
    wait_until(lambda: svc.snapshot().mode == "tracking", 5, "tracking")
    return target


def _call(url: str, token: str, method: str = "GET", body: Any = None, lease: str | None = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    if lease is not None:
        req.add_header("X-Lease-Id", lease)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.loads(resp.read() or b"null")


def _path_points(tip: np.ndarray, axis: np.ndarray) -> list[list[float]]:
    """A 3 × 3 mm square beside the tip, perpendicular to the shaft."""
    u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    corners = [(0, 0), (1, 0), (1, 1), (0, 1)]
    return [(tip + 0.003 * (a * u + b * v)).tolist() for a, b in corners]


def _sim_tip_errors(points: list[list[float]], speed: float) -> np.ndarray:
    """The same path through the simulated service (ticked directly), for comparison."""
    svc = ControlService(rate_hz=RATE, deadman_s=None)  # ticks driven by hand: no deadman
    svc.take_control(A)
    svc.enable(A)
    pid = svc.run_path(A, points, speed, closed=True)
    errs = []
    for _ in range(int(60 * RATE)):
        s = svc.tick()
        if s.path_id == pid and s.mode == "path":
            errs.append(s.tip_error_m)
        if svc.path_outcome(pid) is not None:
            break
    return np.asarray(errs)


def test_a_rest_path_is_followed_on_the_peers_like_in_simulation(tracking_rig: Rig) -> None:
    from workstation.api.app import create_app
    from workstation.api.server import ApiServer

    rig = tracking_rig
    svc = rig.svc
    _wait_ready(svc)
    token = "t" * 32
    api = ApiServer(create_app(svc, token, lease_timeout_s=30.0, scene_port=0), "127.0.0.1", free_port())
    api.start()
    try:
        base = f"{api.url}/api/v1"
        state = _call(f"{base}/state", token)
        assert state["hardware"] and state["arm_link"] == "ready" and state["cable_link"] == "ready", state["fault"]
        lease = _call(f"{base}/control", token, "POST")["lease_id"]
        # The beats start with the lease: a slow POST /paths (its workspace check) on a loaded machine
        # took longer than the deadman, and the path posted after the stop never ran.
        stop = threading.Event()

        beats: list[float] = []  # each heartbeat's round trip [s], or inf for one that failed

        def direct_beats() -> None:  # past HTTP too: on a loaded 2-core machine an HTTP beat took > 0.5 s
            holder = svc.holder
            while holder is not None and not stop.wait(0.1):
                with contextlib.suppress(ServiceError):
                    svc.heartbeat(holder)

        def heartbeats() -> None:  # the deadman: the holder speaks at least every 0.5 s
            while not stop.wait(0.1):
                t0 = time.monotonic()
                try:
                    _call(f"{base}/control/heartbeat", token, "POST", lease=lease)
                except OSError:  # keep beating: one failed call must not end the holder's life
                    beats.append(math.inf)
                else:
                    beats.append(time.monotonic() - t0)

        beater = threading.Thread(target=heartbeats, daemon=True)
        beater.start()
        direct = threading.Thread(target=direct_beats, daemon=True)
        direct.start()
        try:
            _call(f"{base}/enable", token, "POST", lease=lease)
            snap = svc.snapshot()
            points = _path_points(np.asarray(snap.model_tip_m), np.asarray(snap.entry_axis))
            speed = 0.005
            body = {"points_m": points, "speed_m_s": speed, "closed": True}
            posted = _call(f"{base}/paths", token, "POST", body, lease=lease)
            start = svc.snapshot().seq
            ended = wait_until(
                lambda: (p := _call(f"{base}/paths/{posted['id']}", token))["state"] in ("done", "stopped") and p,
                30,
                "the path's end",
                state=lambda: _seen(svc),
                poll_s=0.1,  # a client's pace: polling every 5 ms kept the pipe busy and delayed the beats
            )
        finally:
            stop.set()
            beater.join(5.0)
            direct.join(5.0)
        seen = svc.snapshots_since(start)
        faults = sorted({s.fault for s in seen if s.fault})
        periods = [s.period_s for s in seen]
        reasons = sorted({s.stop_reason for s in seen if s.stop_reason})
        assert ended["state"] == "done", (
            f"the path stopped at {ended['fraction']:.0%}: {faults} {reasons}; "
            f"loop period max {max(periods) * 1e3:.1f} ms; "
            f"heartbeat round trip max {max(beats, default=0) * 1e3:.0f} ms; "
            f"arm peer: {ur_stats(rig.host)}"
        )
    finally:
        api.stop()
    on_path = [s for s in seen if s.path_id == posted["id"] and s.mode == "path"]
    assert len(on_path) > 100 and all(s.hardware for s in on_path)
    assert max(s.rcm_distance_m for s in seen) <= snap.eps_m
    assert not any(s.fault for s in seen) and all(s.status == "solved" for s in on_path)
    hw = np.array([s.tip_error_m for s in on_path])
    sim = _sim_tip_errors(points, speed)
    print(
        f"\ntip error on the peers: mean {hw.mean() * 1e3:.4f} mm, max {hw.max() * 1e3:.4f} mm; "
        f"simulation: mean {sim.mean() * 1e3:.4f} mm, max {sim.max() * 1e3:.4f} mm; "
        f"RCM max {max(s.rcm_distance_m for s in seen) * 1e3:.4f} mm"
    )
    assert abs(hw.mean() - sim.mean()) <= 1e-4  # the target: the simulation's ± 0.1 mm


def test_a_killed_arm_peer_stops_motion_and_blocks_enabling(rig: Rig) -> None:
    svc = rig.svc
    _start_moving(svc)
    before = svc.snapshot().seq
    t_kill = time.time()
    rig.ur.kill()
    faulted = wait_until(
        lambda: next((s for s in svc.snapshots_since(before) if s.fault), None), 5, "the fault to show"
    )
    after_kill = [s for s in svc.snapshots_since(before) if s.seq <= faulted.seq and s.wall_s > t_kill]
    print(f"\nkilled → fault shown after {len(after_kill)} periods: {faulted.fault}")
    assert not faulted.enabled and faulted.mode == "fault" and faulted.arm_link == "fault"
    with pytest.raises(ServiceError, match="cannot enable motion: arm"):
        svc.enable(A)


def test_a_killed_cable_peer_faults_within_its_status_bound(rig: Rig) -> None:
    """On the shipped defaults: the drive's status stream silent for ``status_timeout_s`` (250 ms)
    is lost, motion stops; shorter gaps before it were only late."""
    svc = rig.svc
    _start_moving(svc)
    bound = load_hardware_config(rig.config_path, RATE).cable.status_timeout_s
    before = svc.snapshot().seq
    t_kill = time.time()
    assert rig.cable is not None
    rig.cable.kill()
    faulted = wait_until(
        lambda: next((s for s in svc.snapshots_since(before) if "cable" in s.fault), None), 5, "the cable fault"
    )
    after = faulted.wall_s - t_kill
    print(f"\ncable peer killed → fault shown after {after * 1e3:.0f} ms (bound {bound * 1e3:g} ms): {faulted.fault}")
    assert not faulted.enabled and faulted.cable_link == "fault" and "silent" in faulted.fault
    assert bound - 0.03 <= after <= bound + 0.05  # the last status came ≤ one 20 ms event period before the kill


def test_a_cable_fault_holds_the_arm_and_reset_recovers(rig: Rig) -> None:
    svc = rig.svc
    _start_moving(svc, dx_m=0.006)
    rig.cable.signal(signal.SIGUSR1)  # peer-only hook: the drive faults
    faulted = wait_until(lambda: "cable" in (s := svc.snapshot()).fault and s, 5, "the cable fault")
    assert not faulted.enabled and faulted.cable_link == "fault"
    # Nothing more is commanded: the arm settles on its last servo target (servoStop) and stays.
    wait_until(lambda: len(svc.snapshots_since(faulted.seq)) > int(0.3 * RATE), 5, "0.3 s")
    settled, sent = svc.snapshot(), ur_stats(rig.host)["servoj_packets"]
    wait_until(lambda: len(svc.snapshots_since(settled.seq)) > 25, 5, "25 more periods")
    assert ur_stats(rig.host)["servoj_packets"] == sent  # the arm peer got no servoJ since
    for s in svc.snapshots_since(settled.seq):
        np.testing.assert_allclose(s.q[:6], settled.q[:6], atol=1e-9)
    with pytest.raises(ServiceError, match="cannot enable motion: cable"):
        svc.enable(A)
    svc.reset_estop(A)  # the operator's reset: fault reset on the drive
    wait_until(lambda: _links_ready(svc), 10, "the cable back")
    svc.enable(A)
    assert svc.snapshot().fault == ""


def _seen(svc: ControlProcess) -> str:
    s = svc.snapshot()
    return f"mode {s.mode}, fault {s.fault!r}, arm {s.arm_link}, cable {s.cable_link}, enabled {s.enabled}"


def test_a_protective_stop_stops_motion_and_the_operator_resumes(rig: Rig) -> None:
    import socket

    svc = rig.svc
    _start_moving(svc, dx_m=0.006)
    with socket.create_connection((rig.host, 29999), timeout=5) as dash:
        dash.recv(1024)  # welcome line
        dash.sendall(b"peer protective stop\n")
        dash.recv(1024)
    stopped = wait_until(
        lambda: "protective" in (s := svc.snapshot()).fault and s, 5, "the protective stop", state=lambda: _seen(svc)
    )
    assert not stopped.enabled
    with pytest.raises(ServiceError, match="protective"):
        svc.enable(A)
    svc.reset_estop(A)  # unlocks the protective stop on the robot's dashboard
    wait_until(lambda: _links_ready(svc), 15, "the arm resumable")
    svc.enable(A)
    target = np.asarray(svc.snapshot().model_tip_m) + [0.0, 0.0, 0.001]
    svc.set_target(A, target)
    wait_until(lambda: float(np.linalg.norm(svc.snapshot().model_tip_m - target)) < 2e-4, 10, "motion again")


def test_serve_hardware_runs_against_the_peers_and_quits_on_sigint(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    host, group, port = unique_endpoints(next(_RIGS))
    ur = ur_peer(host, docked_q(DEFAULT_ANATOMY.lesion_hole)[:6])
    cable = cable_peer(group, port)
    cfg = tmp_path / "hardware.toml"
    cfg.write_text(hardware_toml(host, group, port))
    scene_port, api_port = free_port(), free_port()
    token = "s" * 32
    cmd = [sys.executable, "-m", "workstation", "serve", "--hardware", str(cfg)]
    cmd += ["--port", str(scene_port), "--api-port", str(api_port)]
    proc = subprocess.Popen(
        cmd,
        cwd=Path(__file__).resolve().parents[2],
        env={**os.environ, "WORKSTATION_TOKEN": token},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert proc.stdout is not None
        lines: list[str] = []
        while not any("REST API:" in ln for ln in lines):
            line = proc.stdout.readline()
            assert line, "serve exited: " + "".join(lines)
            lines.append(line)
        banner = "".join(lines)
        assert f"HARDWARE: {host}" in banner, banner
        base = f"http://127.0.0.1:{api_port}/api/v1"
        state = wait_until(
            lambda: (s := _call(f"{base}/state", token))["arm_link"] == "ready" and s["cable_link"] == "ready" and s,
            15,
            "both links ready through the API",
        )
        assert state["hardware"] and state["fault"] == ""
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
        assert "stopped." in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
        ur.close()
        cable.close()


def test_serve_hardware_refuses_a_bad_config_in_one_line(tmp_path: Path) -> None:
    import subprocess
    import sys

    cfg = tmp_path / "hw.toml"
    cfg.write_text('[arm]\nhots = "x"\n[cable]\n')
    r = subprocess.run(
        [sys.executable, "-m", "workstation", "serve", "--hardware", str(cfg), "--api-port", "0"],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"error: hardware config {cfg}: [arm] unknown key 'hots' (did you mean 'host'?)"
    ], r.stderr


def test_a_reset_that_reconnects_the_arm_keeps_the_loop_on_time_and_commands_nothing(rig: Rig) -> None:
    """Recovery off the loop: the arm's controller killed and back, the holder's reset reconnects
    (ur_rtde's reconnect(), in the control process's heavy-request thread) while the loop keeps its
    period (≤ 2 periods), publishes every period, answers other requests, and sends no servoJ."""
    svc = rig.svc
    wait_until(lambda: _links_ready(svc), 15, "both links ready", state=lambda: _seen(svc))
    svc.take_control(A)
    assert rig.ur is not None
    rig.ur.kill()
    wait_until(lambda: "arm" in svc.snapshot().fault, 5, "the arm fault")
    rig.ur = ur_peer(rig.host, rig.q0[:6])  # the controller is back (a new process: no servoJ yet)
    time.sleep(0.5)
    baseline = svc.snapshot()
    before = baseline.seq
    out: list[BaseException | None] = []

    def reset() -> None:
        try:
            svc.reset_estop(A)
            out.append(None)
        except BaseException as exc:
            out.append(exc)

    t = threading.Thread(target=reset, daemon=True)
    t0 = time.monotonic()
    t.start()
    answers = []
    while t.is_alive():
        c0 = time.monotonic()
        svc.heartbeat(A)  # another request, answered while the reset runs
        answers.append(time.monotonic() - c0)
        time.sleep(0.005)
    took = time.monotonic() - t0
    t.join()
    assert out == [None], out
    ready = wait_until(lambda: _links_ready(svc) and svc.snapshot(), 5, "the arm back", state=lambda: _seen(svc))
    seen = [s for s in svc.snapshots_since(before) if s.seq <= ready.seq]
    assert [s.seq for s in seen] == list(range(before + 1, ready.seq + 1))  # every period published
    period_max = max(s.period_s for s in seen)
    print(
        f"\nreset with a reconnect: {took * 1e3:.0f} ms; loop period max {period_max * 1e3:.2f} ms during it "
        f"(the second before: {baseline.period_max_s * 1e3:.2f} ms); {len(answers)} heartbeats answered "
        f"meanwhile, slowest {max(answers, default=0) * 1e3:.1f} ms"
    )
    # A reset on the loop's thread stalls it for 0.5-1 s (ur_rtde's reconnect and destructors); off
    # it, the loop keeps its period but for a loaded machine's usual jitter: ≤ 2 periods, or its own
    # largest period of the second before plus 10 periods.
    bound = max(2.0 / RATE, baseline.period_max_s + 10.0 / RATE)
    assert period_max <= bound, f"{period_max * 1e3:.2f} ms (before the reset: {baseline.period_max_s * 1e3:.2f})"
    assert answers and max(answers) < took  # not queued behind the reset
    assert ur_stats(rig.host)["servoj_packets"] == 0  # nothing commanded: motion is off until enabled
    svc.enable(A)


def _threads(pid: int) -> list[tuple[int, int, int]]:
    """(tid, scheduling policy, real-time priority) of every thread of ``pid`` (/proc/PID/task/*/stat)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        out.append((int(task.name), int(fields[38]), int(fields[37])))  # fields 41 and 40 of proc(5)
    return out


def test_the_drivers_threads_run_real_time_below_the_loop(rig: Rig) -> None:
    """At normal priority a driver thread preempted by other programs while it holds the GIL stalls
    the SCHED_FIFO loop, and a starved heartbeat thread quick-stops the drive: in the control process
    the drivers' threads run SCHED_FIFO 38, below the loop (40) and the request thread (39)."""
    import os

    svc = rig.svc
    wait_until(lambda: _links_ready(svc), 15, "both links ready", state=lambda: _seen(svc))
    if not svc.scheduling.startswith("SCHED_FIFO"):
        pytest.skip(f"no SCHED_FIFO here ({svc.scheduling})")
    assert svc.pid is not None
    threads = _threads(svc.pid)
    fifo = {tid: prio for tid, policy, prio in threads if policy == os.SCHED_FIFO}
    print(f"\ncontrol process: {len(threads)} threads, SCHED_FIFO: {sorted(fifo.values())}")
    assert sorted(fifo.values())[-2:] == [39, 40]  # the request thread and the loop
    drivers = [p for p in fifo.values() if p == 38]
    assert len(drivers) >= 5, threads  # CAN notifier, sender, supervisor, heartbeat, UR keep-alive (+ ur_rtde's)
