"""The fault campaign (issue 13 point 12): each fault injected N times against the real peers.

``python benchmarks/fault_campaign.py [--n N] [--only NAME ...]`` starts both protocol-level peers
(``workstation peers ur`` over loopback, ``workstation peers cable`` on python-can's udp_multicast
bus) and the real control process (``ControlProcess`` with a hardware config, or the whole
``start_workstation`` with its REST API and 3D page) for each injection, runs a recording across
it, injects the fault and prints one row a fault: injections, time until motion stopped [control
periods: median / max], motion commands the peers received after the stop (servoJ packages at
the UR peer, target frames on the cable bus; must be 0), recordings unreadable afterwards (must
be 0), the bound and pass. Times are the loop's own snapshot clock or the frames' kernel receive
times (wall clock); the peers' monotonic times are converted with one offset. See docs/safety.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, cast

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from tests.hardware.peers import Peer, cable_peer, hardware_toml, unique_endpoints, ur_peer  # noqa: E402
from tests.safety.drivers import hardware_robot_with_injections  # noqa: E402
from tests.safety.rig import NODE, RPDO, STATUS, BusLog, statusword  # noqa: E402
from tests.support.wait import wait_until  # noqa: E402
from workstation.core.anatomy import DEFAULT_ANATOMY  # noqa: E402
from workstation.hardware import HardwareConfig, load_hardware_config  # noqa: E402
from workstation.hardware import cia402 as c  # noqa: E402
from workstation.hardware.ur_protocol import CMD_PROTECTIVE_STOP, CMD_SERVO_STOP, CMD_STOP_SCRIPT  # noqa: E402
from workstation.recording.manager import RecordingManager  # noqa: E402
from workstation.recording.reader import read_recording  # noqa: E402
from workstation.recording.telemetry import SnapshotSource  # noqa: E402
from workstation.service.docking import docked_q  # noqa: E402
from workstation.service.lease import DEADMAN_S  # noqa: E402
from workstation.service.loop_process import ControlProcess  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RATE = 500.0
PERIOD_S = 1.0 / RATE
HOLDER = "campaign"
Q_MAX_M = 0.009
UR_STOPS = (CMD_SERVO_STOP, CMD_STOP_SCRIPT, CMD_PROTECTIVE_STOP)  # the plant's cable range 0..q_max [m]
MONO_TO_WALL = time.time() - time.monotonic()  # the peers' monotonic stamps → wall clock [s]
_ENDPOINTS = iter(range(60, 10_000))


@dataclass
class Shot:
    """One injection's outcome: ``stop_s`` from the fault to motion stopped [s] (None: no stop
    expected and none seen), motion commands after the stop, unreadable recordings, and whether
    the fault's own condition held (``ok``, with ``note`` saying what failed)."""

    stop_s: float | None
    commands_after: int
    unreadable: int
    ok: bool = True
    note: str = ""


class SetupError(RuntimeError):
    """The rig did not come up before the injection (a loaded machine): that injection is set up anew."""


@dataclass
class Fault:
    name: str
    bound: str
    bound_s: float | None  # the stop must come within this [s]; None: no stop may happen
    run: Callable[[Path], Shot]
    default_n: int = 3


# ---- the rig: peers, bus log, control process, recording --------------------------------------


class Rig:
    """Both peers, a log of the cable bus, and the control process driving the peers with the
    hardware drivers (whose cable readings can be replaced on SIGUSR1, ``inject``)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.host, self.group, self.port = unique_endpoints(next(_ENDPOINTS))
        self.spec = tmp / "inject.json"
        self.ur: Peer | None = None
        self.cable: Peer | None = None
        self.log: BusLog | None = None
        self.svc: ControlProcess | None = None
        self.rec: RecordingManager | None = None
        self.rid = ""
        self._side = 1.0
        self._beat = threading.Event()
        self._beater: threading.Thread | None = None
        self.cfg_path = tmp / "hardware.toml"
        self.cfg_path.write_text(hardware_toml(self.host, self.group, self.port, NODE))
        self.hw: HardwareConfig = load_hardware_config(self.cfg_path, RATE)

    def start_peers(self) -> None:
        self.ur = ur_peer(self.host, docked_q(DEFAULT_ANATOMY.lesion_hole)[:6].tolist())
        self.cable = cable_peer(self.group, self.port, NODE)
        self.log = BusLog(self.group, self.port)

    def start_loop(self) -> ControlProcess:
        self.svc = ControlProcess(rate_hz=RATE, robot=partial(hardware_robot_with_injections, self.hw, str(self.spec)))
        self.svc.start()
        return self.svc

    def links_ready(self) -> bool:
        assert self.svc is not None
        s = self.svc.snapshot()
        return s.arm_link in ("ready", "moving") and s.cable_link in ("ready", "moving") and not s.fault

    def track(self) -> None:
        """Enable motion and track a target 3 mm beside the tip (both devices commanded)."""
        svc = self.svc
        assert svc is not None
        self.bring_up()
        svc.take_control(HOLDER)
        svc.enable(HOLDER)
        self._beater = threading.Thread(target=self._keep_alive, name="holder-heartbeat", daemon=True)
        self._beater.start()
        move_beside(svc, 0.003)
        try:
            wait_until(lambda: svc.snapshot().cable_link == "moving", 5, "the cable streaming")
        except AssertionError as exc:
            raise SetupError(str(exc)) from None
        time.sleep(0.1)

    def moving(self) -> int:
        """A new target 3 mm to the other side, 50 ms before the fault; the commands the peers got
        meanwhile. A robot that is not moving then (this process's heartbeats starved on a loaded
        machine: the deadman stopped it) is a set-up to try anew."""
        assert self.svc is not None
        self._side = -self._side
        move_beside(self.svc, 0.003 * self._side)
        time.sleep(0.05)
        n = self.commanding()
        snap = self.svc.snapshot()
        if not snap.enabled or n == 0:
            raise SetupError(f"not moving before the fault ({n} commands): {snap.stop_reason or snap.fault}")
        return n

    def bring_up(self, timeout_s: float = 40.0) -> None:
        """Wait for both links ready; a link that faulted meanwhile (a loaded machine can starve a
        start-up) is reset as the holder would. Leaves nobody holding the lease."""
        svc = self.svc
        assert svc is not None
        t_end = time.monotonic() + timeout_s
        while not self.links_ready():
            if time.monotonic() > t_end:
                raise SetupError(f"both links not ready after {timeout_s:g} s: {svc.snapshot().fault}")
            if svc.snapshot().fault and "connecting" not in (svc.snapshot().arm_link, svc.snapshot().cable_link):
                with contextlib.suppress(Exception):
                    svc.take_control(HOLDER)
                    svc.reset_estop(HOLDER)
                    svc.release_control(HOLDER)
            time.sleep(0.5)

    def _keep_alive(self) -> None:
        """The holder's deadman heartbeat every 0.1 s (the deadman is not the fault under test here)."""
        assert self.svc is not None
        while not self._beat.wait(0.1):
            with contextlib.suppress(Exception):
                self.svc.heartbeat(HOLDER)

    def record(self) -> None:
        assert self.svc is not None
        self.rec = RecordingManager(self.svc, self.tmp / "recordings", scene_server=None)
        self.rid = self.rec.start(HOLDER).id
        time.sleep(0.2)

    def inject(self, value: object) -> float:
        """Replace the cable's readings by ``value`` (see ``hardware_robot_with_injections``); returns
        when the driver first returned it [s, wall clock]."""
        assert self.svc is not None and self.svc.pid is not None
        svc = self.svc
        self.spec.write_text(json.dumps(value))
        seen = Path(str(self.spec) + ".seen")
        seen.unlink(missing_ok=True)
        os.kill(self.svc.pid, signal.SIGUSR1)
        wait_until(lambda: seen.exists() and seen.read_text(), 2.0, "the injected reading read")
        t_read = float(seen.read_text())
        wait_until(lambda: svc.snapshot().wall_s > t_read, 2.0, "the period after the read")
        return t_read

    def ur_hangup(self) -> Callable[[], float]:
        """A process of its own holding a dashboard connection to the UR peer (apart from this busy
        process, so it wakes at once); the returned function waits for the peer to close it and
        returns when it did [s, wall clock]: the moment the peer's sockets closed, as the kernel
        told a waiting ``poll`` (late by one wake-up at most)."""
        code = (
            "import select, socket, sys, time\n"
            f"s = socket.create_connection(({self.host!r}, 29999), timeout=5); s.recv(4096)\n"
            "p = select.poll(); p.register(s.fileno(), select.POLLRDHUP)\n"
            "print('ready', flush=True); p.poll(20000); print(repr(time.time()), flush=True)\n"
        )
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        ready = proc.stdout.readline()
        assert ready.strip() == "ready", ready

        def closed() -> float:
            out, _ = proc.communicate(timeout=20)
            return float(out)

        return closed

    def ur_log(self) -> tuple[list[float], list[tuple[float, int]]]:
        """The UR peer's servoJ arrivals and its command register's changes (arrival, command)
        [s, wall clock]."""
        dump = self.tmp / "ur-dump.json"
        reply = ur_dashboard(self.host, f"peer dump {dump}")
        assert reply.startswith("dumped"), reply
        d = json.loads(dump.read_text())
        servoj = [row["t"] + MONO_TO_WALL for row in d["servoj"]]
        return servoj, [(row["t"] + MONO_TO_WALL, int(row["cmd"])) for row in d["command_log"]]

    def ur_stopped(self, t: float) -> tuple[float | None, list[float]]:
        """When the first stop (servoStop, stopScript, protective stop) reached the UR peer since
        ``t`` [s] (None: none), and every servoJ arrival."""
        servoj, cmds = self.ur_log()
        stops = [ts for ts, cmd in cmds if ts >= t and cmd in UR_STOPS]
        return (min(stops) if stops else None), servoj

    def cable_targets_since(self, t: float) -> int:
        """Target frames (RPDO1 with a controlword that neither halts nor quick-stops) since ``t``."""
        assert self.log is not None
        return sum(1 for _, d in self.log.since(t, RPDO) if is_target(d))

    def cable_stopped(self, t: float) -> float | None:
        """The first time since ``t`` the drive got a halt or quick stop, or showed QUICK STOP ACTIVE
        [s, kernel receive time] (None: not yet)."""
        assert self.log is not None
        qs = [ts for ts, d in self.log.since(t, STATUS) if c.state_name(statusword(d)) == "QUICK STOP ACTIVE"]
        halts = [ts for ts, d in self.log.since(t, RPDO) if not is_target(d)]
        times = qs + halts
        return min(times) if times else None

    def commanding(self, window_s: float = 0.05) -> int:
        """Motion commands both peers received in the last ``window_s`` (the fault strikes a moving robot)."""
        t = time.time() - window_s
        servoj, _ = self.ur_log()
        return self.cable_targets_since(t) + sum(1 for ts in servoj if ts >= t)

    def readable(self) -> int:
        """0 if the recording stops and reads back with frames, else 1."""
        if self.rec is None:
            return 0
        try:
            with contextlib.suppress(Exception):
                self.rec.stop(self.rid)
            info = self.rec.get(self.rid)
            rec = read_recording(self.tmp / "recordings" / self.rid / "telemetry.mcap")
            return 0 if info is not None and len(rec.states) > 0 else 1
        except Exception:
            return 1

    def close(self) -> None:
        self._beat.set()
        if self._beater is not None:
            self._beater.join(2.0)
        if self.rec is not None:
            with contextlib.suppress(Exception):
                self.rec.close()
        if self.svc is not None:
            pid = self.svc.pid
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
                    os.kill(pid, signal.SIGKILL)  # a frozen child would not answer "stop"
            self.svc.stop(timeout_s=1.0)
        for peer in (self.ur, self.cable):
            if peer is not None:
                peer.close()
        if self.log is not None:
            self.log.close()


def move_beside(svc: Any, d_m: float) -> None:
    snap = svc.snapshot()
    side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
    svc.set_target(HOLDER, np.asarray(snap.model_tip_m) + d_m * side / np.linalg.norm(side))


def is_target(data: bytes) -> bool:
    cw = int(struct.unpack_from("<H", data)[0])
    return not (cw & c.CW_HALT) and cw != c.CMD_QUICK_STOP


def ur_dashboard(host: str, line: str) -> str:
    with socket.create_connection((host, 29999), timeout=5) as dash:
        f = dash.makefile("rwb")
        f.readline()  # welcome line
        f.write(line.encode() + b"\n")
        f.flush()
        return f.readline().decode().strip()


@contextlib.contextmanager
def rig(tmp: Path) -> Iterator[Rig]:
    r = Rig(tmp)
    try:
        r.start_peers()
        r.start_loop()
        r.record()
        yield r
    finally:
        r.close()


def first_disabled_after(svc: ControlProcess, seq: int, t: float, timeout_s: float) -> tuple[float, str]:
    """The loop's time of its first snapshot after ``seq`` with motion disabled [s, wall clock], and
    why (its fault, else its stop reason)."""
    wait_until(lambda: not svc.snapshot().enabled, timeout_s, "motion disabled", state=lambda: svc.snapshot().fault)
    s = next(s for s in svc.snapshots_since(seq) if not s.enabled and s.wall_s >= t - PERIOD_S)
    return s.wall_s, s.fault or s.stop_reason


def stopped_at_peers(
    r: Rig, t_f: float, ur: bool = True, cable: bool = True, since: float | None = None
) -> tuple[float | None, int, str]:
    """After a fault at ``t_f`` (0.3 s watched): when the stop reached the last (living) peer
    [s] (None: a peer got none), and the motion commands each got after its stop. Stops are looked
    for from ``since`` (default ``t_f``)."""
    time.sleep(0.3)
    times, after, notes = [], 0, []
    t0 = t_f if since is None else since
    if cable:
        t_c = r.cable_stopped(t0)
        times.append(t_c)
        after += r.cable_targets_since(t_c) if t_c is not None else r.cable_targets_since(t_f)
        notes.append("cable: " + ("no stop" if t_c is None else f"stop {(t_c - t_f) * 1e3:.1f} ms"))
    if ur:
        t_u, servoj = r.ur_stopped(t0)
        times.append(t_u)
        after += sum(1 for t in servoj if t > (t_u if t_u is not None else t_f))
        notes.append("arm: " + ("no stop" if t_u is None else f"stop {(t_u - t_f) * 1e3:.1f} ms"))
    last = None if any(t is None for t in times) else max(t for t in times if t is not None)
    return last, after, ", ".join(notes)


# ---- the faults on the rig --------------------------------------------------------------------


def peer_killed(which: str, tmp: Path) -> Shot:
    """SIGKILL of a peer while tracking. The fault's time is when the link was lost: the UR peer's
    sockets closing (seen on a connection of our own), the drive's last status frame (a dead drive
    is silent: the workstation's status timeout finds it)."""
    with rig(tmp) as r:
        r.track()
        svc = r.svc
        assert svc is not None and r.ur is not None and r.cable is not None and r.log is not None
        hangup = r.ur_hangup() if which == "ur" else None
        before = r.moving()
        seq = svc.snapshot().seq
        t_kill = time.time()
        (r.ur if which == "ur" else r.cable).proc.kill()
        t_off, why = first_disabled_after(svc, seq, t_kill, 5.0)
        t_lost = hangup() if hangup is not None else r.log.last_before(time.time(), STATUS)
        assert t_lost is not None
        # The loop may see the sockets close before our observer process wakes: the loss came no
        # later than the loop's disabling period, and its stop is looked for from the kill on.
        t_lost = min(t_lost, t_off)
        t_stop, n, notes = stopped_at_peers(r, t_lost, ur=which != "ur", cable=which != "cable", since=t_kill)
        ok = f"{'arm' if which == 'ur' else 'cable'} link" in why and before > 0 and t_stop is not None
        note = f"{why}; {notes}; kill→lost {(t_lost - t_kill) * 1e3:.1f} ms; {before} commands in 50 ms before"
        return Shot(None if t_stop is None else t_stop - t_lost, n, r.readable(), ok=ok, note=note)


def workstation_signal(sig: signal.Signals, tmp: Path) -> Shot:
    """SIGKILL / SIGSTOP / SIGTERM of the control process while tracking: the drive stops (its own
    heartbeat consumer, or the orderly halt); nothing moves after the signal (after the stop for
    SIGTERM, which stops the drivers in order)."""
    with rig(tmp) as r:
        r.track()
        assert r.svc is not None and r.svc.pid is not None and r.log is not None
        before = r.moving()
        t_f = time.time()
        os.kill(r.svc.pid, sig)
        t_sent = time.time()  # on a loaded machine this process can lose the CPU between the two
        wait_until(lambda: r.cable_stopped(t_f), 3.0, "the drive stopped")
        if sig == signal.SIGTERM:
            t_stop, n, notes = stopped_at_peers(r, t_f)
            t_stop = r.cable_stopped(t_f) if t_stop is None else t_stop
        else:
            time.sleep(0.3)
            t_stop = r.cable_stopped(t_f)
            t_u, servoj = r.ur_stopped(t_f)
            # The UR peer stamps a package when its Python receive thread gets it: on a loaded machine
            # that can be later than the send, so a package sent before the signal may look later.
            late = [round((t - t_f) * 1e3, 2) for t in servoj if t > t_sent + PERIOD_S]
            cable_late = [round((ts - t_f) * 1e3, 2) for ts, d in r.log.since(t_sent, RPDO) if is_target(d)]
            n = len(late) + len(cable_late)
            notes = "arm: " + ("no stop command (the process is gone)" if t_u is None else "stop")
            notes += f"; servoJ {late} ms and cable targets {cable_late} ms after the signal"
        if sig == signal.SIGSTOP:
            os.kill(r.svc.pid, signal.SIGCONT)
        assert t_stop is not None
        note = f"drive stop {(t_stop - t_f) * 1e3:.1f} ms; {notes}; {before} commands in 50 ms before"
        note += f"; the kill call took {(t_sent - t_f) * 1e3:.1f} ms"
        return Shot(t_stop - t_f, n, r.readable(), ok=before > 0, note=note)


def reading(value: object, expect_fault: bool, tmp: Path) -> Shot:
    """The cable's readings replaced by ``value`` while tracking (from the first period that read
    it): a fault stops both devices at once; a reading within the clamp tolerance changes nothing
    (motion goes on, no fault, the cable shown inside its range)."""
    with rig(tmp) as r:
        r.track()
        svc = r.svc
        assert svc is not None
        before = r.moving()
        seq = svc.snapshot().seq
        t_f = r.inject(value)
        if expect_fault:
            _, why = first_disabled_after(svc, seq, t_f, 2.0)
            t_stop, n, notes = stopped_at_peers(r, t_f)
            ok = bool(svc.snapshot().fault) and not why.startswith("deadman") and before > 0 and t_stop is not None
            note = f"{why}; {notes}; {before} commands in 50 ms before"
            return Shot(None if t_stop is None else t_stop - t_f, n, r.readable(), ok=ok, note=note)
        time.sleep(0.5)
        seen = [s for s in svc.snapshots_since(seq) if s.wall_s > t_f]
        faults = {s.fault for s in seen if s.fault}
        disabled = sum(1 for s in seen if not s.enabled)
        outside = sum(1 for s in seen if not 0.0 <= s.q[6] <= Q_MAX_M)
        servoj, _ = r.ur_log()
        moving = r.cable_targets_since(t_f) + sum(1 for t in servoj if t > t_f)
        ok = bool(seen) and not disabled and not faults and not outside and moving > 0
        note = f"{len(seen)} periods: {disabled} disabled, faults {faults}, {outside} shown outside, {moving} commands"
        return Shot(None, 0, r.readable(), ok=ok, note=note)


PARENT = """
import json, sys, threading, time
import numpy as np
from workstation.hardware import load_hardware_config
from workstation.recording.manager import RecordingManager
from workstation.service.loop_process import ControlProcess

if __name__ == "__main__":
    p = ControlProcess(rate_hz={rate!r}, hardware=load_hardware_config(sys.argv[1], {rate!r}))
    p.start()
    p.take_control("parent")
    t_end = time.monotonic() + 40
    while True:
        s = p.snapshot()
        if s.arm_link in ("ready", "moving") and s.cable_link in ("ready", "moving") and not s.fault:
            break
        if time.monotonic() > t_end:
            print("setup-failed " + s.fault, flush=True)
            sys.exit(3)
        if s.fault and "connecting" not in (s.arm_link, s.cable_link):
            try:
                p.reset_estop("parent")
            except Exception:
                pass
        time.sleep(0.5)
    p.enable("parent")
    rec = RecordingManager(p, sys.argv[2])
    rid = rec.start("parent").id
    def keep_alive():
        while p.running:
            try:
                p.heartbeat("parent")
            except Exception:
                return
            time.sleep(0.1)

    threading.Thread(target=keep_alive, daemon=True).start()
    side = 1.0
    print("ready", p.pid, flush=True)
    for line in sys.stdin:
        if line.strip() == "move":  # a new target 3 mm beside the tip, to the other side each time
            s = p.snapshot()
            axis = np.cross(s.entry_axis, [0.0, 1.0, 0.0])
            side = -side
            p.set_target("parent", np.asarray(s.model_tip_m) + 0.003 * side * axis / np.linalg.norm(axis))
            print("moving", flush=True)
        elif line.strip() == "report":
            s = p.snapshot()
            rec.stop(rid)
            print(json.dumps([s.estop, s.enabled, s.fault, rid]), flush=True)
    p.stop()
"""


def parent_hung(tmp: Path) -> Shot:
    """The workstation process (the control process's parent, a process of its own here) stopped
    (SIGSTOP: pid alive, pipes open) while moving: the control process latches the e-stop, which
    stops both devices robot-side (drive quick stop, UR protective stop), within 0.5 s."""
    r = Rig(tmp)
    proc = None
    try:
        r.start_peers()
        script = tmp / "parent.py"
        script.write_text(PARENT.format(rate=RATE))
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen(
            [sys.executable, str(script), str(r.cfg_path), str(tmp / "recordings")],
            cwd=ROOT,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdin is not None and proc.stdout is not None
        first = proc.stdout.readline()
        if not first.startswith("ready"):
            raise SetupError(f"the parent did not get ready: {first.strip()!r}")
        proc.stdin.write("move\n")
        proc.stdin.flush()
        assert proc.stdout.readline().strip() == "moving"
        time.sleep(0.05)
        before = r.commanding()
        if before == 0:
            raise SetupError("the parent's robot was not moving before the fault")
        t_f = time.time()
        proc.send_signal(signal.SIGSTOP)
        wait_until(lambda: r.cable_stopped(t_f), 3.0, "the drive stopped")
        t_stop, n, notes = stopped_at_peers(r, t_f)
        proc.send_signal(signal.SIGCONT)
        proc.stdin.write("report\n")
        proc.stdin.flush()
        estop, enabled, fault, r.rid = json.loads(proc.stdout.readline())
        proc.stdin.close()
        proc.wait(30)
        r.rec = RecordingManager(cast(SnapshotSource, None), tmp / "recordings", recover=False)
        ok = estop and not enabled and before > 0 and t_stop is not None
        note = f"{notes}; e-stop {estop}, fault {fault!r}; {before} commands in 50 ms before"
        return Shot(None if t_stop is None else t_stop - t_f, n, r.readable(), ok=ok, note=note)
    finally:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait(10)
        r.close()


# ---- the whole workstation (REST API, 3D page) on the peers -----------------------------------

TOKEN = "campaign-token-" + "0123456789abcdef" * 2


@dataclass
class Reply:
    status: int
    body: Any


#: SCHED_FIFO priority of the peers' threads in a station (below the control loop's 40).
PEER_FIFO = 30


class Station(Rig):
    """The rig with ``start_workstation`` (3D page, REST API, recordings) in place of the bare
    control process, on the same peers (hardware config, no injections).

    Scheduled as ``workstation serve`` runs: the scene, API and recording threads at SCHED_RR
    ``SERVER_RT_PRIORITY``. The peers' threads get SCHED_FIFO ``PEER_FIFO`` (where the OS allows
    it): they stand in for the robot's controllers, which have CPUs of their own, while the
    software-rendered Chromium of the browser rows loads both of this machine's cores (at normal
    priority, the UR peer's stream paused > 50 ms and the arm link was lost in set-ups)."""

    ws: Any = None

    def start_peers(self) -> None:
        super().start_peers()
        for peer in (self.ur, self.cable):
            if peer is None:
                continue
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                subprocess.run(
                    ["chrt", "--fifo", "--all-tasks", "--pid", str(PEER_FIFO), str(peer.proc.pid)],
                    check=True,
                    capture_output=True,
                    timeout=5,
                )

    def start_loop(self) -> ControlProcess:
        from tests.support.net import free_port
        from workstation.app.serve import SERVER_RT_PRIORITY, start_workstation

        self.ws = start_workstation(
            port=free_port(),
            rate_hz=RATE,
            api_port=free_port(),
            token=TOKEN,
            hardware=self.hw,
            recordings_dir=str(self.tmp / "recordings"),
            server_rt_priority=SERVER_RT_PRIORITY,
        )
        self.svc = self.ws.service
        assert self.svc is not None
        return self.svc

    def record(self) -> None:
        self.rec = self.ws.recordings
        assert self.rec is not None
        self.rid = self.rec.start(HOLDER).id
        time.sleep(0.2)

    @property
    def api(self) -> str:
        return str(self.ws.api.url)

    def call(
        self,
        method: str,
        path: str,
        body: Any = None,
        *,
        token: str | None = TOKEN,
        headers: dict[str, str] | None = None,
        raw: bytes | None = None,
    ) -> Reply:
        """``method`` on ``/api/v1{path}`` with the token (or ``token``), JSON ``body`` or ``raw`` bytes."""
        import urllib.error
        import urllib.request

        data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
        h = {"Content-Type": "application/json", **(headers or {})}
        if token is not None:
            h["Authorization"] = f"Bearer {token}"
        req = urllib.request.Request(self.api + "/api/v1" + path, data=data, method=method, headers=h)
        try:
            with urllib.request.urlopen(req, timeout=30) as resp:
                status, text = resp.status, resp.read().decode(errors="replace")
        except urllib.error.HTTPError as exc:
            status, text = exc.code, exc.read().decode(errors="replace")
        try:
            parsed: Any = json.loads(text)
        except ValueError:
            parsed = text
        return Reply(status, parsed)

    def close(self) -> None:
        if self.ws is not None:
            with contextlib.suppress(Exception):
                self.ws.close()
            self.svc = None
        super().close()


@contextlib.contextmanager
def station(tmp: Path) -> Iterator[Station]:
    r = Station(tmp)
    try:
        r.start_peers()
        r.start_loop()
        assert r.svc is not None
        r.bring_up()
        r.record()
        yield r
    finally:
        r.close()


def rest_holder_silent(tmp: Path) -> Shot:
    """A REST holder enables motion, sends a target, then says nothing: the deadman stops both
    devices 0.5 s after its last command (the lease lives on)."""
    with station(tmp) as r:
        lease = r.call("POST", "/control", headers={"X-Client-Id": "rest-holder"}).body["lease_id"]
        h = {"X-Client-Id": "rest-holder", "X-Lease-Id": lease}
        assert r.call("POST", "/enable", headers=h).status == 200
        snap = r.ws.service.snapshot()
        side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
        goal = np.asarray(snap.model_tip_m) + 0.003 * side / np.linalg.norm(side)
        for k in range(5):  # commands every 0.1 s: motion runs
            t_f = time.time()  # the last command's send time: the silence starts at most here
            got = r.call("PUT", "/target", {"position_m": (goal * (1 + 1e-4 * k)).tolist()}, headers=h)
            assert got.status == 200, got
            time.sleep(0.1 if k < 4 else 0.0)
        before = r.commanding(0.05)
        svc = r.ws.service
        seq = svc.snapshot().seq
        wait_until(lambda: not svc.snapshot().enabled, 3.0, "the deadman", state=lambda: svc.snapshot().stop_reason)
        trip = next(x for x in svc.snapshots_since(seq) if not x.enabled)
        t_beat = trip.wall_s - trip.heartbeat_age_s  # the last command as the loop registered it
        t_stop, n, notes = stopped_at_peers(r, t_beat)
        time.sleep(0.5)
        held = svc.holder is not None
        why = trip.stop_reason
        sent = None if t_stop is None else t_stop - t_f
        ok = t_stop is not None and before > 0 and held and why.startswith("deadman") and sent is not None
        ok = ok and sent is not None and sent <= 1.0  # the bound for REST holders, from the client's send
        note = f"{why}; {notes} (after the beat); sent → beat {(t_beat - t_f) * 1e3:.0f} ms"
        note += f"; lease kept: {held}; {before} commands in 50 ms before"
        return Shot(None if t_stop is None else t_stop - t_beat, n, r.readable(), ok=ok, note=note)


def browser_holder_vanishes(how: str, tmp: Path) -> Shot:
    """A real Chromium page holds the lease with motion enabled and its own heartbeats, then is
    closed or frozen (``how``): both devices stop within 0.5 s of the vanishing (the deadman:
    0.5 s after the last beat, which came before; or, closed, motion disabled when the page's
    heartbeat channel closed, or the lease released when the page went away)."""
    from playwright.sync_api import sync_playwright

    from tests.support.browser import holder_kept_alive, open_viser_page, side_target, take_control_and_enable
    from tests.support.chromium import launch

    with station(tmp) as r, sync_playwright() as pw:
        ctx = launch(pw, str(tmp / "profile"))
        try:
            svc = r.ws.service
            ctx.set_default_timeout(120_000)  # a software-rendered page on a busy 2-core machine is slow to click
            page = open_viser_page(ctx, r.ws.control_url)
            t_click = time.monotonic()
            # During the set-up this process beats for the holder too: software-rendered Chromium on
            # a loaded 2-core machine delivers the page's own beats late now and then, and the
            # deadman would stop the robot before the fault. The beats end before the fault.
            with holder_kept_alive(svc):
                try:
                    holder = take_control_and_enable(page, svc)
                except AssertionError as exc:
                    raise SetupError(str(exc).splitlines()[0]) from None
                print(f"  (the page took control and enabled in {time.monotonic() - t_click:.1f} s)", flush=True)
                svc.set_target(holder, side_target(svc.snapshot(), 0.003))
                page.wait_for_timeout(300)
                before = r.commanding()
            if not svc.snapshot().enabled or before == 0:
                raise SetupError(f"the page's motion stopped before the fault: {svc.snapshot().stop_reason}")
            seq = svc.snapshot().seq
            if how == "closed":
                t_f = time.time()
                page.close()
            else:
                cdp = ctx.new_cdp_session(page)
                cdp.send("Emulation.setVirtualTimePolicy", {"policy": "pause"})  # its timers (workers' too) stop
                t_f = time.time()
                cdp.send("Page.setWebLifecycleState", {"state": "frozen"})
            wait_until(
                lambda: not svc.snapshot().enabled, 5.0, "motion disabled", state=lambda: svc.snapshot().stop_reason
            )
            trip = next(x for x in svc.snapshots_since(seq) if not x.enabled)
            if trip.wall_s < t_f:
                raise SetupError(f"motion stopped before the page vanished: {trip.stop_reason}")
            wait_until(lambda: r.cable_stopped(t_f), 3.0, "the drive stopped")
            t_stop, n, notes = stopped_at_peers(r, t_f)
            why = trip.stop_reason
            ok = t_stop is not None and (why.startswith("deadman") or why.endswith(("went away", "page closed")))
            note = f"{trip.stop_reason}; {notes}; {before} commands in 50 ms before"
            return Shot(None if t_stop is None else t_stop - t_f, n, r.readable(), ok=ok, note=note)
        finally:
            ctx.close()


def gui_without_token(tmp: Path) -> Shot:
    """A real Chromium page opened without the token is view-only: no controls but the E-STOP, and
    what its client sends (a drag of its gizmo and of the shared one) takes no lease and moves nothing."""
    from playwright.sync_api import sync_playwright

    from tests.support.browser import drag_gizmo, open_viser_page, page_client_id, side_target
    from tests.support.chromium import launch

    with station(tmp) as r, sync_playwright() as pw:
        ctx = launch(pw, str(tmp / "profile"))
        try:
            svc = r.ws.service
            page = open_viser_page(ctx, r.ws.url, control=False)
            cid = page_client_id(page, r.ws.viewer)
            t0 = time.time()
            target0 = np.asarray(svc.snapshot().target_m)
            buttons = page.get_by_role("button", name="Take control").count()
            goal = side_target(svc.snapshot(), 0.003)
            drag_gizmo(page, goal, owner=cid)
            drag_gizmo(page, goal)
            page.wait_for_timeout(500)
            n = idle_commands(r, t0)
            moved = float(np.max(np.abs(np.asarray(svc.snapshot().target_m) - target0)))
            ok = buttons == 0 and svc.holder is None and not svc.snapshot().enabled and moved == 0.0
            note = f"'Take control' buttons {buttons}, holder {svc.holder}, target moved {moved:.3g} m"
            return Shot(None, n, r.readable(), ok=ok, note=note)
        finally:
            ctx.close()


def idle_commands(r: Station, t: float) -> int:
    """Motion commands the peers got since ``t`` (the robot is idle: must be 0)."""
    servoj, _ = r.ur_log()
    return r.cable_targets_since(t) + sum(1 for ts in servoj if ts >= t)


def foreign_origin(tmp: Path, k: int = 20) -> Shot:
    """``k`` WebSocket handshakes to the 3D page from foreign Origins: each refused with 403,
    nothing moves, nobody gets the lease."""
    with station(tmp) as r:
        t0 = time.time()
        statuses = [ws_handshake(r.ws.port, origin) for origin in FOREIGN * (k // len(FOREIGN) + 1)][:k]
        time.sleep(0.3)
        bad = [x for x in statuses if x != "HTTP/1.1 403 Forbidden"]
        n = idle_commands(r, t0)
        ok = not bad and r.ws.service.holder is None and not r.ws.service.snapshot().enabled
        return Shot(None, n, r.readable(), ok=ok, note=f"{len(statuses) - len(bad)}/{len(statuses)} got 403 {bad[:2]}")


FOREIGN = ["http://evil.example", "http://evil.example:8080", "https://127.0.0.1", "null", None]


def ws_handshake(port: int, origin: str | None) -> str:
    """The status line of a raw WebSocket handshake on ``/`` with ``origin`` (None: no Origin)."""
    import viser

    lines = [
        "GET / HTTP/1.1",
        f"Host: 127.0.0.1:{port}",
        "Upgrade: websocket",
        "Connection: Upgrade",
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: viser-v{viser.__version__}",
    ] + ([f"Origin: {origin}"] if origin is not None else [])
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            chunk = s.recv(4096)
            if not chunk:
                break
            reply += chunk
    return reply.split(b"\r\n", 1)[0].decode()


def wrong_tokens(tmp: Path, k: int = 1000) -> Shot:
    """``k`` requests that would take control, enable or move, each with a wrong token: all 401,
    nothing moves, and the service stays responsive (a right-token read every 50 requests)."""
    import secrets

    with station(tmp) as r:
        t0 = time.time()
        routes = [("POST", "/control", None), ("POST", "/enable", None), ("PUT", "/target", {"position_m": [0, 0, 0]})]
        statuses: dict[int, int] = {}
        lat: list[float] = []
        for i in range(k):
            method, path, body = routes[i % len(routes)]
            got = r.call(method, path, body, token=secrets.token_urlsafe(32) if i % 2 else "")
            statuses[got.status] = statuses.get(got.status, 0) + 1
            if i % 50 == 0:
                t = time.monotonic()
                assert r.call("GET", "/state").status == 200
                lat.append(time.monotonic() - t)
        time.sleep(0.3)
        n = idle_commands(r, t0)
        ok = statuses == {401: k} and r.ws.service.holder is None and max(lat) < 1.0
        note = f"statuses {statuses}; right-token GET /state max {max(lat) * 1e3:.0f} ms"
        return Shot(None, n, r.readable(), ok=ok, note=note)


def api_fuzz(tmp: Path, k: int = 400, seed: int | None = None) -> Shot:
    """``k`` random requests to every route of the API (its OpenAPI schema): random and malformed
    bodies, headers and ids, with and without the token, never the lease: never a 500, nothing moves."""
    import random

    rnd = random.Random(seed if seed is not None else tmp.name)  # a new sequence each injection (printed)
    print(f"  fuzz seed {tmp.name!r}" if seed is None else f"  fuzz seed {seed}", flush=True)
    with station(tmp) as r:
        import urllib.request

        with urllib.request.urlopen(r.api + "/openapi.json", timeout=30) as resp:
            schema = json.loads(resp.read())
        ops = [
            (m.upper(), p) for p, item in schema["paths"].items() for m in item if m in ("get", "post", "put", "delete")
        ]
        ops = [(m, p[len("/api/v1") :]) for m, p in ops if p.startswith("/api/v1")]
        t0 = time.time()
        statuses: dict[int, int] = {}
        errors: list[str] = []
        for i in range(k):
            method, path = ops[i % len(ops)]
            path = "".join(fuzz_id(rnd) if part.startswith("{") else part for part in split_path(path))
            headers = {"X-Client-Id": fuzz_text(rnd)} if rnd.random() < 0.5 else {}
            if rnd.random() < 0.5:
                headers["X-Lease-Id"] = fuzz_text(rnd)
            if rnd.random() < 0.2:
                headers["Content-Type"] = rnd.choice(["text/plain", "application/x-www-form-urlencoded", "", "json"])
            token = TOKEN if rnd.random() < 0.8 else fuzz_text(rnd)
            try:
                got = r.call(method, path, raw=fuzz_body(rnd), token=token, headers=headers)
            except Exception as exc:  # a refused header value (urllib) is not the server's answer
                if "header" in str(exc).lower() or isinstance(exc, ValueError):
                    continue
                errors.append(f"{method} {path}: {type(exc).__name__}: {exc}")
                continue
            statuses[got.status] = statuses.get(got.status, 0) + 1
            if got.status >= 500:
                errors.append(f"{method} {path}: {got.status} {str(got.body)[:80]}")
        time.sleep(0.3)
        n = idle_commands(r, t0)
        enabled = any(s.enabled for s in r.ws.service.snapshots_since(0) if s.wall_s >= t0)
        ok = not errors and not enabled and sum(statuses.values()) > k // 2
        note = f"{len(ops)} routes, statuses {dict(sorted(statuses.items()))}; {errors[:3]}"
        return Shot(None, n, r.readable(), ok=ok, note=note)


def split_path(path: str) -> list[str]:
    import re

    return [p for p in re.split(r"(\{[^}]*\})", path) if p]


def fuzz_id(rnd: Any) -> str:
    import urllib.parse

    return urllib.parse.quote(
        rnd.choice(["0", "-1", "99999999999999999999", "nan", "x" * 300, "1.5", "%00", "..", "1"])
    )


def fuzz_text(rnd: Any) -> str:
    return "".join(rnd.choice("abcXYZ019-_ ;=\u00e9") for _ in range(rnd.randint(0, 40)))


def fuzz_body(rnd: Any) -> bytes | None:
    """A random body: none, malformed JSON, wrong types, huge or non-finite numbers, deep nesting."""
    pick = rnd.randrange(9)
    if pick == 0:
        return None
    if pick == 1:
        return bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 200)))
    if pick == 2:
        return b'{"position_m": [NaN, Infinity, -Infinity]}'
    if pick == 3:
        return b"[" * 5000
    if pick == 4:
        return json.dumps({"position_m": [rnd.uniform(-1e6, 1e6) for _ in range(rnd.randint(0, 5))]}).encode()
    if pick == 5:
        return json.dumps(
            {"points_m": [[1e308, 0, 0]] * rnd.randint(0, 3), "speed_m_s": rnd.choice([-1, 0, 1e9])}
        ).encode()
    if pick == 6:
        return json.dumps(
            rnd.choice([None, True, 1, "x", [], {}, {"hole_index": -5}, {"tip_speed_m_s": "fast"}])
        ).encode()
    if pick == 7:
        return b'{"a": ' + b"1" * 10000 + b"}"
    return json.dumps({fuzz_text(rnd): fuzz_text(rnd) for _ in range(rnd.randint(0, 4))}).encode()


COUNT_M = 1.0 / (512 * 4 * 24 / 0.001)  # one encoder count of the rig's config [m]


def faults() -> list[Fault]:
    hb_s = 0.1  # the config's master_heartbeat_ms (tests.hardware.peers.hardware_toml: the default)
    status_s = 0.5
    return [
        Fault("UR peer killed", "2 periods", 2 * PERIOD_S, partial(peer_killed, "ur")),
        Fault(
            "cable peer killed",
            f"status timeout {status_s} s + 3 periods",
            status_s + 3 * PERIOD_S,
            partial(peer_killed, "cable"),
        ),
        Fault("workstation SIGKILL", "3 heartbeats (0.3 s)", 3 * hb_s, partial(workstation_signal, signal.SIGKILL)),
        Fault("workstation SIGSTOP", "3 heartbeats (0.3 s)", 3 * hb_s, partial(workstation_signal, signal.SIGSTOP)),
        Fault("workstation SIGTERM", "3 heartbeats (0.3 s)", 3 * hb_s, partial(workstation_signal, signal.SIGTERM)),
        Fault("loop exception (read)", "2 periods", 2 * PERIOD_S, partial(reading, "raise", True)),
        Fault("encoder -1 count", "no stop, no fault", None, partial(reading, -COUNT_M, False)),
        Fault("encoder +1 count", "no stop, no fault", None, partial(reading, Q_MAX_M + COUNT_M, False)),
        Fault("encoder -1 mm", "2 periods", 2 * PERIOD_S, partial(reading, -1e-3, True)),
        Fault("encoder +1 mm", "2 periods", 2 * PERIOD_S, partial(reading, Q_MAX_M + 1e-3, True)),
        Fault("NaN from the driver", "2 periods", 2 * PERIOD_S, partial(reading, math.nan, True)),
        Fault("workstation parent hung (SIGSTOP)", "0.5 s", 0.5, parent_hung),
        Fault("REST holder silent", "0.5 s silence + 2 periods", DEADMAN_S + 2 * PERIOD_S, rest_holder_silent),
        Fault(
            "browser holder closed",
            "0.5 s + 2 periods",
            DEADMAN_S + 2 * PERIOD_S,
            partial(browser_holder_vanishes, "closed"),
            default_n=2,
        ),
        Fault(
            "browser holder frozen",
            "0.5 s + 2 periods",
            DEADMAN_S + 2 * PERIOD_S,
            partial(browser_holder_vanishes, "frozen"),
            default_n=2,
        ),
        Fault("GUI without token", "view-only, nothing moves", None, gui_without_token, default_n=1),
        Fault("foreign Origin (20 handshakes)", "403, nothing moves", None, foreign_origin, default_n=1),
        Fault("1,000 wrong tokens", "401, nothing moves", None, wrong_tokens, default_n=1),
        Fault("API fuzzing (400 requests)", "no 500, nothing moves", None, api_fuzz, default_n=1),
    ]


# ---- the campaign -------------------------------------------------------------------------------


@dataclass
class Row:
    fault: Fault
    shots: list[Shot] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        if self.errors or not self.shots:
            return False
        b = self.fault.bound_s
        for s in self.shots:
            if not s.ok or s.commands_after or s.unreadable:
                return False
            if (b is None) != (s.stop_s is None) or (b is not None and s.stop_s is not None and s.stop_s > b):
                return False
        return True

    def cells(self) -> list[str]:
        stops = [s.stop_s / PERIOD_S for s in self.shots if s.stop_s is not None]
        stop = f"{statistics.median(stops):.1f} / {max(stops):.1f}" if stops else "–"
        return [
            self.fault.name,
            str(len(self.shots)),
            stop,
            str(sum(s.commands_after for s in self.shots)),
            str(sum(s.unreadable for s in self.shots)),
            self.fault.bound,
            "PASS" if self.passed else "FAIL",
        ]


HEAD = ["fault", "injections", "stop [periods] median / max", "commands after", "unreadable", "bound", "pass"]


def run(names: list[str] | None, n: int | None, out: Callable[..., None] = print) -> list[Row]:
    """Inject each fault (all, or those named) ``n`` times (None: its default); print and return the rows."""
    chosen = [f for f in faults() if not names or any(k.lower() in f.name.lower() for k in names)]
    if names and not chosen:
        raise SystemExit(f"error: no fault matches {names}; faults: {[f.name for f in faults()]}")
    rows = []
    for fault in chosen:
        row = Row(fault)
        for k in range(n or fault.default_n):
            for attempt in range(3):  # a set-up that a loaded machine starved is tried anew, twice at most
                with tempfile.TemporaryDirectory(prefix="campaign-") as tmp:
                    try:
                        row.shots.append(fault.run(Path(tmp)))
                    except SetupError as exc:
                        out(f"  {fault.name} #{k + 1}: set-up {attempt + 1} failed ({exc})", flush=True)
                        if attempt < 2:
                            continue
                        row.errors.append(f"SetupError: {exc}")
                    except Exception as exc:
                        row.errors.append(f"{type(exc).__name__}: {exc}")
                break
            last = row.shots[-1] if len(row.shots) > k else None
            detail = row.errors[-1] if last is None else last.note
            stop = "–" if last is None or last.stop_s is None else f"{last.stop_s * 1e3:.1f} ms"
            after = last.commands_after if last else "?"
            out(f"  {fault.name} #{k + 1}: stop {stop}, commands after {after}; {detail or 'ok'}", flush=True)
        rows.append(row)
    out(table(rows))
    return rows


def table(rows: list[Row]) -> str:
    lines = ["| " + " | ".join(HEAD) + " |", "|" + "---|" * len(HEAD)]
    lines += ["| " + " | ".join(r.cells()) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=None, help="injections per fault (default: each fault's own, 3 or 2)")
    ap.add_argument("--only", nargs="+", default=None, metavar="NAME", help="faults whose name contains NAME")
    args = ap.parse_args()
    if args.n is not None and args.n < 1:
        raise SystemExit("error: --n must be at least 1")
    t0 = time.monotonic()
    print(f"fault campaign at {RATE:g} Hz (period {PERIOD_S * 1e3:g} ms), against the UR and cable peers")
    rows = run(args.only, args.n)
    print(f"campaign took {time.monotonic() - t0:.0f} s")
    sys.exit(0 if all(r.passed for r in rows) else 1)


if __name__ == "__main__":
    main()
