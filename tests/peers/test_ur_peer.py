"""The UR peer's wire format, checked without ur_rtde: raw RTDE packages over loopback, pure helpers.

The peer must speak what the real controller speaks (big-endian packages: uint16 size incl. the
3-byte header, uint8 type), reject unknown outputs with NOT_FOUND and inputs claimed by another
connection with IN_USE, and return outputs in recipe order with the canonical types.
"""

from __future__ import annotations

import json
import signal
import socket
import struct
from pathlib import Path
from typing import Any

import pytest

from workstation.hardware.ur_protocol import field_type
from workstation.peers.ur_controller import PeerConfig, UrController
from workstation.peers.ur_ports import complete_program, dashboard_reply
from workstation.peers.ur_rtde_codec import Recipe, pack_recipe


class Rtde:
    """A minimal RTDE client (protocol 2) for the tests."""

    def __init__(self, host: str) -> None:
        self.sock = socket.create_connection((host, 30004), timeout=3.0)

    def send(self, ptype: str, payload: bytes = b"") -> None:
        self.sock.sendall(struct.pack(">HB", len(payload) + 3, ord(ptype)) + payload)

    def recv(self) -> tuple[str, bytes]:
        head = self._exact(3)
        size, ptype = struct.unpack(">HB", head)
        return chr(ptype), self._exact(size - 3)

    def recv_type(self, ptype: str) -> bytes:
        """The next package of ``ptype`` (data packages in between are skipped)."""
        for _ in range(1000):
            t, payload = self.recv()
            if t == ptype:
                return payload
        raise AssertionError(f"no {ptype!r} package")

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            assert chunk, "peer closed the connection"
            buf += chunk
        return buf

    def close(self) -> None:
        self.sock.close()


def test_handshake_outputs_in_recipe_order_with_canonical_types(ur_peers: Any) -> None:
    peer = ur_peers("--q0", "0.5,-1,1,-1,-1.5,0.25")
    c = Rtde(peer.host)
    try:
        c.send("V", struct.pack(">H", 2))
        assert c.recv_type("V") == b"\x01"
        c.send("v")
        assert struct.unpack(">IIII", c.recv_type("v"))[:2] == (5, 11)
        names = "timestamp,actual_q,robot_mode,safety_mode,runtime_state,output_int_register_0,"
        c.send("O", struct.pack(">d", 500.0) + names.encode())
        reply = c.recv_type("O")
        assert reply[0] == 1
        assert reply[1:].decode() == "DOUBLE,VECTOR6D,INT32,INT32,UINT32,INT32"
        c.send("S")
        assert c.recv_type("S") == b"\x01"
        data = c.recv_type("U")
        rid, ts, *rest = struct.unpack(">Bd6diiIi", data)
        assert rid == 1 and ts > 0
        assert rest[:6] == [0.5, -1.0, 1.0, -1.0, -1.5, 0.25]
        assert rest[6:9] == [7, 1, 1]  # running, normal, stopped (no program yet)
        c.send("P")
        assert c.recv_type("P") == b"\x01"
    finally:
        c.close()


def test_not_found_and_in_use(ur_peers: Any) -> None:
    peer = ur_peers()
    a, b = Rtde(peer.host), Rtde(peer.host)
    try:
        for c in (a, b):
            c.send("V", struct.pack(">H", 2))
            c.recv_type("V")
        a.send("O", struct.pack(">d", 125.0) + b"timestamp,no_such_field")
        reply = a.recv_type("O")
        assert reply[0] == 0 and reply[1:].decode() == "DOUBLE,NOT_FOUND"
        a.send("I", b"input_int_register_0,input_double_register_3")
        reply = a.recv_type("I")
        assert reply[0] == 1 and reply[1:].decode() == "INT32,DOUBLE"
        a.send("I", b"input_int_register_0")  # the same connection may reuse its own fields
        assert a.recv_type("I")[0] == 2
        b.send("I", b"input_double_register_3,input_int_register_5")
        reply = b.recv_type("I")
        assert reply[0] == 0 and reply[1:].decode() == "IN_USE,INT32"
        b.send("I", b"output_int_register_0")  # an output is not an input
        assert b.recv_type("I")[1:].decode() == "NOT_FOUND"
    finally:
        a.close()
        b.close()


def test_inputs_written_by_a_data_package_reach_the_registers(ur_peers: Any) -> None:
    peer = ur_peers()
    c = Rtde(peer.host)
    try:
        c.send("V", struct.pack(">H", 2))
        c.recv_type("V")
        c.send("I", b"input_int_register_0,input_double_register_0")
        assert c.recv_type("I")[0] == 1
        c.send("O", struct.pack(">d", 500.0) + b"input_int_register_0,input_double_register_0")
        assert c.recv_type("O")[0] == 1
        c.send("S")
        c.recv_type("S")
        c.send("U", struct.pack(">Bid", 1, 42, 2.5))
        for _ in range(200):
            rid, i0, d0 = struct.unpack(">Bid", c.recv_type("U"))
            if (i0, d0) == (42, 2.5):
                break
        else:
            raise AssertionError("the written inputs never came back")
        assert peer.stats()["input_packages"] == {"1:42": 1}
    finally:
        c.close()


def test_log_written_on_sigterm(ur_peers: Any, tmp_path: Path) -> None:
    log = tmp_path / "peer.json"
    peer = ur_peers("--log", str(log))
    peer.proc.send_signal(signal.SIGTERM)
    assert peer.proc.wait(timeout=10) == 0
    d = json.loads(log.read_text())
    assert d["servoj_packets"] == 0 and d["trajectory"] == [] and d["rate_hz"] == 500


@pytest.mark.parametrize(
    ("name", "inputs", "expected"),
    [
        ("actual_q", False, "VECTOR6D"),
        ("timestamp", False, "DOUBLE"),
        ("robot_status_bits", False, "UINT32"),
        ("output_int_register_23", False, "INT32"),
        ("output_double_register_47", False, "DOUBLE"),
        ("output_double_register_48", False, None),
        ("input_int_register_5", False, "INT32"),
        ("input_int_register_5", True, "INT32"),
        ("output_int_register_5", True, None),
        ("external_force_torque", True, "VECTOR6D"),
        ("actual_q", True, None),
        ("nonsense", False, None),
    ],
)
def test_field_types(name: str, inputs: bool, expected: str | None) -> None:
    assert field_type(name, inputs) == expected


def test_complete_program_needs_the_top_level_end() -> None:
    text = "def rtde_control():\n    if x:\n        y()\n    end\n"
    assert complete_program(text) == (None, text)
    name, rest = complete_program(text + "end\nsec foo():\n")
    assert name == "rtde_control" and rest == "sec foo():\n"


def test_pack_recipe_fills_unmodelled_fields_with_zeros() -> None:
    types = ["DOUBLE", "VECTOR6D", "INT32", "UINT32"]
    fmt = struct.Struct(">Bd6diI")
    recipe = Recipe(3, ["timestamp", "target_TCP_pose", "output_int_register_2", "runtime_state"], types, fmt)
    out = pack_recipe(recipe, {"timestamp": 1.5, "out_int": [0, 0, 9], "runtime_state": 2})
    assert fmt.unpack(out) == (3, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9, 2)


def test_dashboard_protective_stop_and_unlock() -> None:
    ctrl = UrController(PeerConfig())  # no ports: the dashboard logic alone
    ctrl.start_program("rtde_control")
    assert dashboard_reply(ctrl, "running") == "Program running: true"
    assert dashboard_reply(ctrl, "peer protective stop") == "peer: protective stop"
    assert dashboard_reply(ctrl, "safetymode") == "Safetymode: PROTECTIVE_STOP"
    assert dashboard_reply(ctrl, "running") == "Program running: false"
    assert dashboard_reply(ctrl, "unlock protective stop") == "Protective stop releasing"
    assert dashboard_reply(ctrl, "safetymode") == "Safetymode: NORMAL"
    assert dashboard_reply(ctrl, "unlock protective stop").startswith("Cannot unlock")
    assert dashboard_reply(ctrl, "stop") == "Stopped"  # ur_rtde expects this even with nothing running
    assert dashboard_reply(ctrl, "PolyscopeVersion").startswith("URSoftware 5.11")
    assert dashboard_reply(ctrl, "robotmode") == "Robotmode: RUNNING"
    assert dashboard_reply(ctrl, "power off") == "Powering off"
    assert dashboard_reply(ctrl, "robotmode") == "Robotmode: POWER_OFF"
    ctrl.start_program("x")
    assert dashboard_reply(ctrl, "running") == "Program running: false"  # no program while powered off
    assert dashboard_reply(ctrl, "bogus").startswith("could not understand")
    assert json.loads(dashboard_reply(ctrl, "peer stats"))["protective_stops"] == 1
