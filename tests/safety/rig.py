"""A rig for the safety tests on hardware: both protocol-level peers as processes, the real control
process (``ControlProcess`` with a hardware config) driving them, and a log of every frame on the
cable's python-can bus (udp_multicast) with its kernel receive time."""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import struct
import threading
from pathlib import Path

import can
import numpy as np

from tests.hardware.peers import Peer, cable_peer, hardware_toml, unique_endpoints, ur_peer
from tests.support.wait import wait_until
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.hardware.config import load_hardware_config
from workstation.service.docking import docked_q
from workstation.service.loop_process import ControlProcess

RATE = 500.0
NODE = 7  # the cable peer's node id (tests/hardware/peers.py)
STATUS, EMCY, RPDO = 0x180 + NODE, 0x80 + NODE, 0x200 + NODE  # the drive's TPDO1, EMCY; its RPDO1
_RIGS = itertools.count(20)  # endpoints apart from tests/hardware's rigs
A = "tester"


class BusLog:
    """Every frame on the bus with its kernel receive time [s, wall clock], from a reader thread."""

    def __init__(self, group: str, port: int) -> None:
        self.bus = can.Bus(interface="udp_multicast", channel=group, port=port)
        self.frames: list[tuple[float, int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="bus-log", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def since(self, t: float, cob_id: int) -> list[tuple[float, bytes]]:
        return [(ts, data) for ts, cid, data in list(self.frames) if cid == cob_id and ts >= t]

    def last_before(self, t: float, cob_id: int) -> float | None:
        times = [ts for ts, cid, _ in list(self.frames) if cid == cob_id and ts < t]
        return max(times) if times else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


def statusword(data: bytes) -> int:
    """TPDO1: statusword (uint16), position actual (int32), mode display (int8)."""
    return int(struct.unpack_from("<H", data)[0])


def position(data: bytes) -> int:
    return int(struct.unpack_from("<i", data, 2)[0])


class Rig:
    """Both peers, the control process tracking a target on them, and a log of the cable bus."""

    def __init__(self, tmp: Path) -> None:
        self.host, self.group, self.port = unique_endpoints(next(_RIGS))
        self.ur: Peer | None = None
        self.cable: Peer | None = None
        self.svc: ControlProcess | None = None
        self.log: BusLog | None = None
        try:
            self.ur = ur_peer(self.host, docked_q(DEFAULT_ANATOMY.lesion_hole)[:6].tolist())
            self.cable = cable_peer(self.group, self.port, NODE)
            self.log = BusLog(self.group, self.port)
            path = tmp / "hardware.toml"
            path.write_text(hardware_toml(self.host, self.group, self.port, NODE))
            self.hw = load_hardware_config(path, RATE)
            self.svc = ControlProcess(rate_hz=RATE, hardware=self.hw)
            self.svc.start()
        except BaseException:
            self.close()
            raise

    def links_ready(self) -> bool:
        assert self.svc is not None
        s = self.svc.snapshot()
        return s.arm_link in ("ready", "moving") and s.cable_link in ("ready", "moving") and not s.fault

    def track(self) -> None:
        """Enable motion and track a target 3 mm beside the tip: both devices are commanded."""
        svc = self.svc
        assert svc is not None
        wait_until(self.links_ready, 15, "both links ready", state=lambda: svc.snapshot().fault)
        svc.take_control(A)
        svc.enable(A)
        snap = svc.snapshot()
        side = np.cross(snap.entry_axis, [0.0, 1.0, 0.0])
        svc.set_target(A, np.asarray(snap.model_tip_m) + 0.003 * side / np.linalg.norm(side))
        wait_until(lambda: svc.snapshot().cable_link == "moving", 5, "the cable streaming")

    def close(self) -> None:
        if self.svc is not None:
            pid = self.svc.pid
            if pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)  # a frozen child would not answer "stop"
            self.svc.stop(timeout_s=1.0)
        for peer in (self.ur, self.cable):
            if peer is not None:
                peer.close()
        if self.log is not None:
            self.log.close()
