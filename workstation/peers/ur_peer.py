"""A protocol-level stand-in for a UR controller: RTDE (30004), dashboard (29999), script port (30003).

For tests and demos without hardware. It speaks the real wire formats well enough for ur_rtde
1.6.5's ``RTDEReceiveInterface``, ``RTDEControlInterface`` and ``DashboardClient``; it is **not**
a simulator of the real controller (no dynamics beyond a simple servo model, no kinematics, no
safety system: a protective stop happens only when a test injects one).

What it emulates
----------------
- **RTDE** (port 30004, protocol 2): ``V`` ``v`` ``O`` ``I`` ``S`` ``P`` ``U`` ``M``. Output
  recipes get the canonical field types in recipe order (``NOT_FOUND`` for unknown names, recipe
  id 0); input fields may be claimed by one connection only (``IN_USE``, recipe id 0). Input
  recipe ids count from 1 per connection. Data packages go out every ``round(rate / f)`` ticks.
- **The ur_rtde control script** (``def rtde_control():``, uploaded to port 30003): its register
  handshake on ``input_int_register_0`` (command) and ``output_int_register_0`` (1 = ready,
  2 = done). Implemented commands: servoJ (11), servoStop (16), setWatchdog (35), the watchdog
  kick (the real-time commands need no handling), stop script (255). Other regular commands are
  acknowledged as done without any effect and counted in ``unknown_commands``.
- **Servo model**: as in the real script, a tick that sees ``input_int_register_0 == 11`` copies
  the q registers into the servo target; the joints then jump to the target at that tick (so a
  target is reached at the first tick after it arrives, within one period), limited to
  ``--max-joint-speed`` [rad/s] per joint. A servoJ whose command register was overwritten
  before the next tick — by a newer servoJ (``servoj_superseded``) or by anything else, e.g. a
  ``kickWatchdog`` (writes 0) sent right after it (``servoj_unseen``) — is never applied, as on
  the real controller, where RTDE inputs are registers sampled once per cycle. servoStop, a
  watchdog stop, a protective stop or the program stopping freeze the joints where they are.
- **Watchdog** (``rtde_set_watchdog("input_int_register_0", f, "stop")``): once set, if no input
  package touches ``input_int_register_0`` for longer than ``1 / f`` [s], the program stops
  (runtime state STOPPED, the arm halts) and the event is recorded in ``watchdog_stops``.
- **Dashboard** (29999): a welcome line, then one reply line per command: ``PolyscopeVersion``,
  ``get serial number``, ``get robot model``, ``is in remote control``, ``robotmode``,
  ``safetymode``, ``safetystatus``, ``programState``, ``running``, ``power on``, ``power off``,
  ``brake release``, ``unlock protective stop``, ``close safety popup``, ``close popup``,
  ``popup …``, ``play``, ``stop``, ``pause``, ``quit``, ``shutdown``.

Peer-only dashboard commands (not part of the real dashboard; for tests and demos)
---------------------------------------------------------------------------------
- ``peer protective stop``: enter a protective stop (safety mode PROTECTIVE_STOP, safety status
  bit 2, the program stops, the arm halts). Cleared by the ordinary ``unlock protective stop``
  (accepted at once here; a real controller waits 5 s), after which the program must be started
  again (ur_rtde: ``reuploadScript``).
- ``peer stats``: one JSON line with the counters (no trajectory).
- ``peer dump PATH``: write the counters and the full trajectory as JSON to PATH; reply
  ``dumped PATH``. ``--log PATH`` writes the same on exit (SIGTERM/SIGINT).
- ``peer reset stats``: zero the counters and the trajectory.

Counters: ``servoj_packets`` (servoJ input packages received), ``servoj_superseded`` and
``servoj_unseen`` (received but never applied, see above), ``gaps`` (inter-arrival intervals
longer than 1.5 periods while servoing) and ``missed_periods`` (the periods those gaps skipped),
``max_interarrival_s``, ``watchdog_stops``, ``protective_stops``, ``scripts_uploaded``,
``commands`` (per id), ``input_packages`` (per "recipe:command"), ``late_ticks`` (ticks that
started more than a period late) and ``max_tick_late_s``, ``tick_sched_fifo`` (whether the tick
thread got SCHED_FIFO). The trajectory holds, per tick while a program runs, ``t`` (the peer's
``time.monotonic()`` [s]), ``q`` [rad] and ``seq`` (the number of the servoJ package applied,
0-based since the last ``peer reset stats``; -1 before the first). Its ``servoj`` list holds per
package ``t`` (arrival, monotonic [s]), ``q`` [rad] and ``dt`` [s]. Both are capped at ``--max-trajectory`` rows.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import signal
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from workstation.core.realtime import try_fifo

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003

# RTDE package types (ASCII codes).
RTDE_REQUEST_PROTOCOL_VERSION = 86  # 'V'
RTDE_GET_URCONTROL_VERSION = 118  # 'v'
RTDE_TEXT_MESSAGE = 77  # 'M'
RTDE_DATA_PACKAGE = 85  # 'U'
RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS = 79  # 'O'
RTDE_CONTROL_PACKAGE_SETUP_INPUTS = 73  # 'I'
RTDE_CONTROL_PACKAGE_START = 83  # 'S'
RTDE_CONTROL_PACKAGE_PAUSE = 80  # 'P'

# struct formats of the RTDE field types (big-endian).
TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

# Canonical types of the controller's output fields (RTDE guide), as far as ur_rtde asks for them.
_V6 = "VECTOR6D"
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": _V6,
    "target_qd": _V6,
    "target_qdd": _V6,
    "target_current": _V6,
    "target_moment": _V6,
    "actual_q": _V6,
    "actual_qd": _V6,
    "actual_current": _V6,
    "actual_current_window": _V6,
    "joint_control_output": _V6,
    "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6,
    "actual_TCP_force": _V6,
    "target_TCP_pose": _V6,
    "target_TCP_speed": _V6,
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": _V6,
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": _V6,
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": _V6,
    "script_control_line": "UINT32",
    "ft_raw_wrench": _V6,
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "time_scale_source": "UINT32",
    "target_current_window": _V6,
    "actual_current_as_torque": _V6,
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
}

# Canonical types of the controller's input fields.
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6,
}

N_REGISTERS = 48  # registers 0..47 (24..47 exist from PolyScope 3.9 / 5.3 on)

# Robot mode, safety mode and runtime state codes (RTDE guide / ur_rtde).
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
RUNTIME_PAUSED = 4

ROBOT_MODE_NAMES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
SAFETY_MODE_NAMES = {1: "NORMAL", 3: "PROTECTIVE_STOP"}

# ur_rtde 1.6.5 control-script command ids (from the script it uploads) and its register handshake.
CMD_NONE = 0
CMD_SERVOJ = 11
CMD_SERVO_STOP = 16
CMD_SET_WATCHDOG = 35
CMD_STOP_SCRIPT = 255
# Commands the script treats as real-time: processed, then "ready" again, no "done"/clear cycle.
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
SCRIPT_READY = 1
SCRIPT_DONE = 2

CONTROLLERS = {
    "cb3": ((3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Aug 16 2021)"),
    "e-series": ((5, 11, 0, 108249), "URSoftware 5.11.0.108249 (Mar 03 2021)"),
}


def field_type(name: str, inputs: bool) -> str | None:
    """The RTDE type of an output (``inputs=False``) or input field name; None if unknown."""
    for prefix, typ in (("int_register_", "INT32"), ("double_register_", "DOUBLE"), ("bit_register_", "BOOL")):
        for side in ("input_", "output_"):
            if name.startswith(side + prefix):
                idx = name[len(side + prefix) :]
                if not idx.isdigit() or int(idx) >= (128 if prefix == "bit_register_" else N_REGISTERS):
                    return None
                if inputs and side == "output_":
                    return None
                return typ
    return (INPUT_TYPES if inputs else OUTPUT_TYPES).get(name)


def _package(ptype: int, payload: bytes) -> bytes:
    return struct.pack(">HB", len(payload) + 3, ptype) + payload


@dataclass
class _Recipe:
    rid: int
    names: list[str]
    types: list[str]
    fmt: struct.Struct
    sources: list[tuple[str, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sources = [_field_source(n) for n in self.names]


@dataclass
class _Conn:
    sock: socket.socket
    addr: tuple[str, int]
    send_lock: threading.Lock = field(default_factory=threading.Lock)
    protocol: int = 1
    output: _Recipe | None = None
    divider: int = 1
    started: bool = False
    inputs: dict[int, _Recipe] = field(default_factory=dict)
    closed: bool = False

    def send(self, data: bytes, *, blocking: bool = True) -> bool:
        """Send one package; with ``blocking=False`` drop it (False) if the socket buffer is full."""
        with self.send_lock:
            if self.closed:
                return False
            try:
                if blocking:
                    self.sock.sendall(data)
                    return True
                n = self.sock.send(data, socket.MSG_DONTWAIT)
                if n < len(data):  # a partial write must complete, or the stream is corrupt
                    self.sock.sendall(data[n:])
                return True
            except BlockingIOError:
                return False
            except OSError:
                self.closed = True
                return False


@dataclass
class PeerConfig:
    """Settings of the stand-in controller.

    Attributes:
        host: loopback (or other local) address to bind all three ports on.
        controller: "cb3" (software 3.15, 125 Hz) or "e-series" (5.11, 500 Hz).
        q0_rad: initial joint angles [rad]. Shape (6,).
        max_joint_speed_rad_s: servo speed limit per joint [rad/s].
        max_trajectory: cap on stored trajectory rows and servoJ packages.
        log_path: JSON written on exit ("" = none).
        verbose: print the protocol events to stderr.
        save_script: write the last uploaded program here ("" = no).
    """

    host: str = "127.0.0.2"
    controller: str = "e-series"
    q0_rad: tuple[float, ...] = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
    max_joint_speed_rad_s: float = 3.15
    max_trajectory: int = 200_000
    log_path: str = ""
    verbose: bool = False
    save_script: str = ""

    @property
    def version(self) -> tuple[int, int, int, int]:
        return CONTROLLERS[self.controller][0]

    @property
    def rate_hz(self) -> float:
        """Controller tick rate [Hz]: 500 on e-Series (major ≥ 5), else 125."""
        return 500.0 if self.version[0] >= 5 else 125.0


class UrPeer:
    """The stand-in controller: three servers and one controller tick thread.

    All robot state is guarded by ``self.lock``; the connection threads write the input registers
    and the tick thread runs the script emulation, the servo model, the watchdog and publishes.
    """

    def __init__(self, cfg: PeerConfig) -> None:
        self.cfg = cfg
        self.period_s = 1.0 / cfg.rate_hz
        self.lock = threading.RLock()
        self.stop_event = threading.Event()
        self.t0 = time.monotonic()
        # robot state
        self.q = list(cfg.q0_rad)
        self.target_q = list(cfg.q0_rad)
        self.qd = [0.0] * 6
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_MODE_NORMAL
        self.runtime_state = RUNTIME_STOPPED
        self.program = ""  # name of the running program, "" if none
        self.remote_control = True
        self.in_int = [0] * N_REGISTERS
        self.in_double = [0.0] * N_REGISTERS
        self.out_int = [0] * N_REGISTERS
        self.out_double = [0.0] * N_REGISTERS
        self.input_owner: dict[str, _Conn] = {}
        # script emulation
        self.executing_cmd = False
        self.servoing = False
        self.servo_target: list[float] | None = None
        self.watchdog_hz = 0.0
        self.last_kick_s = 0.0
        self.conns: list[_Conn] = []
        self._servers: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self.tick_sched_fifo = False
        self.last_tick_s = time.monotonic()
        self.reset_stats()

    # ---- counters ---------------------------------------------------------------------------
    def reset_stats(self) -> None:
        with self.lock:
            self.stats: dict[str, Any] = {
                "controller": self.cfg.controller,
                "version": ".".join(map(str, self.cfg.version)),
                "rate_hz": self.cfg.rate_hz,
                "servoj_packets": 0,
                "servoj_superseded": 0,
                "servoj_unseen": 0,
                "gaps": 0,
                "missed_periods": 0,
                "max_interarrival_s": 0.0,
                "watchdog_stops": [],
                "protective_stops": 0,
                "scripts_uploaded": 0,
                "commands": {},
                "unknown_commands": {},
                "dropped_packages": 0,
                "max_tick_late_s": 0.0,
                "late_ticks": 0,
                "tick_sched_fifo": self.tick_sched_fifo,
                "input_packages": {},
                "rtde_connections": 0,
            }
            self.last_servoj_arrival_s: float | None = None
            self.pending_servoj: int | None = None  # arrived, not yet applied by a tick
            self.arrived_seq = -1  # number of the last servoJ package arrived (0-based)
            self.servo_seq = -1  # number of the servoJ package the joints follow
            # Rows are tuples of numbers, which the garbage collector stops tracking: a list of
            # 60 000 rows holding lists made every full collection walk them (13 ms tick stalls).
            self.trajectory: list[tuple[float, tuple[float, ...], int]] = []
            self.servoj_log: list[tuple[float, tuple[float, ...], float]] = []

    def snapshot_stats(self) -> dict[str, Any]:
        with self.lock:
            out = json.loads(json.dumps(self.stats))
            out["q"] = list(self.q)
            out["runtime_state"] = self.runtime_state
            out["safety_mode"] = self.safety_mode
            out["robot_mode"] = self.robot_mode
            out["watchdog_hz"] = self.watchdog_hz
            out["servoing"] = self.servoing
            out["trajectory_rows"] = len(self.trajectory)
            return out

    def dump(self) -> dict[str, Any]:
        out = self.snapshot_stats()
        with self.lock:  # copy quickly; build the dicts without holding up the controller tick
            traj = list(self.trajectory)
            servoj = list(self.servoj_log)
        out["trajectory"] = [{"t": t, "q": list(q), "seq": s} for t, q, s in traj]
        out["servoj"] = [{"t": t, "q": list(q), "dt": dt} for t, q, dt in servoj]
        return out

    def log(self, msg: str) -> None:
        if self.cfg.verbose:
            print(f"[ur-peer {time.monotonic() - self.t0:9.3f}] {msg}", file=sys.stderr, flush=True)

    # ---- servers ----------------------------------------------------------------------------
    def start(self) -> None:
        """Bind the three ports (raises OSError if taken) and start the threads."""
        for port, handler in (
            (RTDE_PORT, self._serve_rtde),
            (DASHBOARD_PORT, self._serve_dashboard),
            (SCRIPT_PORT, self._serve_script),
        ):
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind((self.cfg.host, port))
            srv.listen(8)
            srv.settimeout(0.2)
            self._servers.append(srv)
            self._spawn(self._accept_loop, srv, handler)
        self._spawn(self._tick_loop)

    def _spawn(self, fn: Any, *args: Any) -> None:
        t = threading.Thread(target=fn, args=args, daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self) -> None:
        self.stop_event.set()
        for s in self._servers:
            s.close()
        with self.lock:
            conns = list(self.conns)
        for c in conns:
            _close(c.sock)

    def _accept_loop(self, srv: socket.socket, handler: Any) -> None:
        while not self.stop_event.is_set():
            try:
                sock, addr = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(handler, sock, addr)

    # ---- RTDE -------------------------------------------------------------------------------
    def _serve_rtde(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        conn = _Conn(sock, addr)
        with self.lock:
            self.conns.append(conn)
            self.stats["rtde_connections"] += 1
        self.log(f"RTDE client {addr}")
        try:
            while not self.stop_event.is_set():
                head = _recv_exact(sock, 3)
                if head is None:
                    break
                size, ptype = struct.unpack(">HB", head)
                payload = _recv_exact(sock, size - 3) if size > 3 else b""
                if payload is None:
                    break
                self._rtde_package(conn, ptype, payload)
        finally:
            with self.lock:
                conn.closed = True
                if conn in self.conns:
                    self.conns.remove(conn)
                for name in [n for n, c in self.input_owner.items() if c is conn]:
                    del self.input_owner[name]
            _close(sock)
            self.log(f"RTDE client {addr} gone")

    def _rtde_package(self, conn: _Conn, ptype: int, payload: bytes) -> None:
        if ptype == RTDE_DATA_PACKAGE:
            self._rtde_input(conn, payload)
        elif ptype == RTDE_REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                conn.protocol = version
            self.log(f"V {version}")
            conn.send(_package(ptype, struct.pack(">B", int(ok))))
        elif ptype == RTDE_GET_URCONTROL_VERSION:
            conn.send(_package(ptype, struct.pack(">IIII", *self.cfg.version)))
        elif ptype == RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS:
            freq = self.cfg.rate_hz
            body = payload
            if conn.protocol >= 2:
                (freq,) = struct.unpack(">d", payload[:8])
                body = payload[8:]
            names = [n for n in body.decode().split(",") if n]
            types = [field_type(n, inputs=False) or "NOT_FOUND" for n in names]
            ok = "NOT_FOUND" not in types and 0 < freq <= self.cfg.rate_hz
            if ok:
                conn.output = _Recipe(1, names, types, struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types)))
                conn.divider = max(1, round(self.cfg.rate_hz / freq))
            self.log(f"O {freq} Hz {len(names)} names ok={ok}: {','.join(names)}")
            rid = 1 if ok else 0
            reply = (struct.pack(">B", rid) if conn.protocol >= 2 else b"") + ",".join(types).encode()
            conn.send(_package(ptype, reply))
        elif ptype == RTDE_CONTROL_PACKAGE_SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            with self.lock:
                types = []
                for n in names:
                    owner = self.input_owner.get(n)
                    if owner is not None and owner is not conn:
                        types.append("IN_USE")
                    else:
                        types.append(field_type(n, inputs=True) or "NOT_FOUND")
                ok = all(t in TYPE_FORMATS for t in types)
                rid = 0
                if ok:
                    rid = len(conn.inputs) + 1
                    for n in names:
                        self.input_owner[n] = conn
                    fmt = struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))
                    conn.inputs[rid] = _Recipe(rid, names, types, fmt)
            self.log(f"I id={rid}: {','.join(names)} -> {','.join(types)}")
            reply = (struct.pack(">B", rid) if conn.protocol >= 2 else b"") + ",".join(types).encode()
            conn.send(_package(ptype, reply))
        elif ptype == RTDE_CONTROL_PACKAGE_START:
            conn.started = conn.output is not None or bool(conn.inputs)
            self.log(f"S -> {conn.started}")
            conn.send(_package(ptype, struct.pack(">B", int(conn.started))))
        elif ptype == RTDE_CONTROL_PACKAGE_PAUSE:
            conn.started = False
            conn.send(_package(ptype, struct.pack(">B", 1)))
        elif ptype == RTDE_TEXT_MESSAGE:
            self.log(f"M {payload!r}")
        else:
            self.log(f"unknown RTDE package type {ptype}")

    def _rtde_input(self, conn: _Conn, payload: bytes) -> None:
        now = time.monotonic()
        rid = payload[0]
        recipe = conn.inputs.get(rid)
        if recipe is None or len(payload) != recipe.fmt.size:
            self.log(f"U with unknown recipe {rid} or size {len(payload)}")
            return
        values = recipe.fmt.unpack(payload)[1:]
        with self.lock:
            for name, value in zip(recipe.names, values, strict=True):
                if name.startswith("input_int_register_"):
                    self.in_int[int(name[19:])] = int(value)
                elif name.startswith("input_double_register_"):
                    self.in_double[int(name[22:])] = float(value)
            if "input_int_register_0" in recipe.names:
                self.last_kick_s = now
                key = f"{rid}:{self.in_int[0]}"
                ip = self.stats["input_packages"]
                ip[key] = ip.get(key, 0) + 1
            if self.program and self.in_int[0] == CMD_SERVOJ and "input_double_register_10" in recipe.names:
                self._on_servoj(now)

    def _on_servoj(self, now: float) -> None:
        """A servoJ package arrived (lock held): count it. The script applies it at its next tick."""
        st = self.stats
        if self.last_servoj_arrival_s is not None and self.servoing:
            gap = now - self.last_servoj_arrival_s
            st["max_interarrival_s"] = max(st["max_interarrival_s"], gap)
            if gap > 1.5 * self.period_s:
                st["gaps"] += 1
                st["missed_periods"] += max(1, round(gap / self.period_s) - 1)
        self.last_servoj_arrival_s = now
        st["servoj_packets"] += 1
        if self.pending_servoj is not None:
            st["servoj_superseded"] += 1  # overwritten before a tick could apply it
        self.arrived_seq += 1
        self.pending_servoj = self.arrived_seq
        self.servoing = True
        if len(self.servoj_log) < self.cfg.max_trajectory:
            self.servoj_log.append((now, tuple(float(v) for v in self.in_double[0:6]), float(self.in_double[8])))

    def _apply_servoj(self) -> None:
        """The script's ``cmd == 11`` branch (lock held): the servo target := the q registers."""
        self.servo_target = [float(v) for v in self.in_double[0:6]]
        self.servoing = True
        if self.pending_servoj is not None:
            self.servo_seq = self.pending_servoj
            self.pending_servoj = None

    # ---- controller tick --------------------------------------------------------------------
    def _tick_loop(self) -> None:
        """The controller tick at ``rate_hz`` (SCHED_FIFO if the OS allows it; see ``stats``)."""
        self.tick_sched_fifo = os.sched_getscheduler(0) == os.SCHED_FIFO or try_fifo(20).startswith("SCHED_FIFO")
        with self.lock:
            self.stats["tick_sched_fifo"] = self.tick_sched_fifo
        tick = 0
        next_t = time.monotonic()
        while not self.stop_event.is_set():
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            late = time.monotonic() - next_t
            if late > self.stats["max_tick_late_s"]:
                self.stats["max_tick_late_s"] = late
            if late > self.period_s:
                self.stats["late_ticks"] += 1
                if late > 5 * self.period_s:  # fell far behind (machine busy): do not try to catch up
                    next_t = time.monotonic()
            tick += 1
            with self.lock:
                now = time.monotonic()
                self._script_step(now)
                self._servo_step(now)
                if self.program and len(self.trajectory) < self.cfg.max_trajectory:
                    self.trajectory.append((now, tuple(self.q), self.servo_seq))
                conns = [c for c in self.conns if c.started and c.output is not None and tick % c.divider == 0]
                values = self._output_values(now)
                packages = [(c, _package(RTDE_DATA_PACKAGE, _pack_recipe(c.output, values))) for c in conns if c.output]
            for c, data in packages:
                if not c.send(data, blocking=False):
                    with self.lock:
                        self.stats["dropped_packages"] += 1

    def _script_step(self, now: float) -> None:
        """One pass of the control script's main loop (lock held)."""
        if not self.program:
            return
        if self.watchdog_hz > 0 and now - self.last_kick_s > 1.0 / self.watchdog_hz:
            self.log(f"watchdog: no input for {now - self.last_kick_s:.4f} s > 1/{self.watchdog_hz} Hz: stop")
            self.stats["watchdog_stops"].append({"t": now, "quiet_s": now - self.last_kick_s})
            self._stop_program()
            return
        cmd = self.in_int[0]
        if cmd != CMD_SERVOJ and self.pending_servoj is not None:
            # like the real script, which reads the servo registers only when it sees cmd 11: a
            # servoJ whose command register was overwritten (e.g. by a watchdog kick, which
            # writes 0) before this tick is never applied
            self.stats["servoj_unseen"] += 1
            self.pending_servoj = None
        if cmd in REALTIME_COMMANDS:
            self._count(cmd)
            if cmd == CMD_SERVOJ:
                self._apply_servoj()
            self.out_int[0] = SCRIPT_READY
        elif cmd == CMD_NONE:
            self.executing_cmd = False
            self.out_int[0] = SCRIPT_READY
        elif not self.executing_cmd:
            self.executing_cmd = True
            self._count(cmd)
            if cmd == CMD_SERVO_STOP:
                self.servoing = False
                self.servo_target = None
                self.pending_servoj = None
                self.target_q = list(self.q)
            elif cmd == CMD_SET_WATCHDOG:
                self.watchdog_hz = float(self.in_double[0])
                self.last_kick_s = now
                self.log(f"watchdog set to {self.watchdog_hz} Hz")
            elif cmd == CMD_STOP_SCRIPT:
                self.log("stop script")
                self._stop_program()
                return
            else:
                self.stats["unknown_commands"][str(cmd)] = self.stats["unknown_commands"].get(str(cmd), 0) + 1
            self.out_int[0] = SCRIPT_DONE

    def _count(self, cmd: int) -> None:
        cmds = self.stats["commands"]
        cmds[str(cmd)] = cmds.get(str(cmd), 0) + 1

    def _servo_step(self, now: float) -> None:
        """Move the joints toward the servo target, at most ``max_joint_speed`` (lock held).

        The speed limit applies over the time since the previous tick (a tick can come late on a
        busy machine; the real controller's cannot, so the limit must not turn that into lag).
        """
        dt = min(max(now - self.last_tick_s, self.period_s), 50 * self.period_s)
        self.last_tick_s = now
        self.qd = [0.0] * 6
        if not (self.program and self.servoing and self.servo_target is not None):
            return
        if self.safety_mode != SAFETY_MODE_NORMAL or self.robot_mode != ROBOT_MODE_RUNNING:
            return
        step_max = self.cfg.max_joint_speed_rad_s * dt
        for j in range(6):
            d = self.servo_target[j] - self.q[j]
            if not math.isfinite(d):
                continue
            d = max(-step_max, min(step_max, d))
            self.q[j] += d
            self.qd[j] = d / dt
        self.target_q = list(self.servo_target)

    def _stop_program(self) -> None:
        """The program stops (lock held): runtime STOPPED, the arm halts where it is."""
        self.program = ""
        self.runtime_state = RUNTIME_STOPPED
        self.servoing = False
        self.servo_target = None
        self.pending_servoj = None
        self.target_q = list(self.q)
        self.watchdog_hz = 0.0
        self.executing_cmd = False
        self.out_int[0] = 0

    def start_program(self, name: str) -> None:
        with self.lock:
            if self.robot_mode != ROBOT_MODE_RUNNING or self.safety_mode != SAFETY_MODE_NORMAL:
                self.log(f"program {name} not started: robot mode {self.robot_mode}, safety mode {self.safety_mode}")
                return
            self._stop_program()
            self.program = name
            self.runtime_state = RUNTIME_PLAYING
            self.out_int[0] = SCRIPT_READY
            self.log(f"program {name} playing")

    def _output_values(self, now: float) -> dict[str, Any]:
        """Values of all output fields the peer models (lock held); the rest are zeros."""
        prog = bool(self.program)
        robot_bits = (1 if self.robot_mode >= 4 else 0) | (2 if prog else 0)
        if self.safety_mode == SAFETY_MODE_PROTECTIVE_STOP:
            safety_bits = 1 << 2
        else:
            safety_bits = 1  # normal mode
        vals: dict[str, Any] = {
            "timestamp": now - self.t0,
            "actual_q": self.q,
            "target_q": self.target_q,
            "actual_qd": self.qd,
            "target_qd": self.qd,
            "robot_mode": self.robot_mode,
            "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode,
            "runtime_state": self.runtime_state,
            "robot_status_bits": robot_bits,
            "safety_status_bits": safety_bits,
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "joint_mode": [253] * 6 if self.robot_mode == ROBOT_MODE_RUNNING else [236] * 6,
        }
        vals["out_int"] = self.out_int
        vals["out_double"] = self.out_double
        vals["in_int"] = self.in_int
        vals["in_double"] = self.in_double
        return vals

    # ---- dashboard --------------------------------------------------------------------------
    def _serve_dashboard(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        self.log(f"dashboard client {addr}")
        try:
            sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
            buf = b""
            while not self.stop_event.is_set():
                chunk = sock.recv(4096)
                if not chunk:
                    break
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    cmd = line.decode(errors="replace").strip()
                    reply = self.dashboard(cmd)
                    self.log(f"dashboard {cmd!r} -> {reply!r}")
                    sock.sendall(reply.encode() + b"\n")
                    if cmd == "quit":
                        return
        except OSError:
            pass
        finally:
            _close(sock)

    def dashboard(self, cmd: str) -> str:
        """The reply line to one dashboard command (without the newline)."""
        c = cmd.strip()
        lc = c.lower()
        with self.lock:
            if lc == "polyscopeversion":
                return CONTROLLERS[self.cfg.controller][1]
            if lc == "version":
                return ".".join(map(str, self.cfg.version))
            if lc == "get serial number":
                return "20000000001"
            if lc == "get robot model":
                return "UR5"
            if lc == "is in remote control":
                return "true" if self.remote_control else "false"
            if lc == "robotmode":
                return f"Robotmode: {ROBOT_MODE_NAMES.get(self.robot_mode, str(self.robot_mode))}"
            if lc == "safetymode":
                return f"Safetymode: {SAFETY_MODE_NAMES.get(self.safety_mode, str(self.safety_mode))}"
            if lc == "safetystatus":
                return f"Safetystatus: {SAFETY_MODE_NAMES.get(self.safety_mode, str(self.safety_mode))}"
            if lc == "programstate":
                state = "PLAYING" if self.program else "STOPPED"
                return f"{state} {self.program or '<unnamed>'}"
            if lc == "running":
                return f"Program running: {'true' if self.program else 'false'}"
            if lc == "power on":
                if self.robot_mode == ROBOT_MODE_POWER_OFF:
                    self.robot_mode = ROBOT_MODE_IDLE
                return "Powering on"
            if lc == "power off":
                self._stop_program()
                self.robot_mode = ROBOT_MODE_POWER_OFF
                return "Powering off"
            if lc == "brake release":
                if self.robot_mode != ROBOT_MODE_POWER_OFF:
                    self.robot_mode = ROBOT_MODE_RUNNING
                return "Brake releasing"
            if lc == "unlock protective stop":
                if self.safety_mode == SAFETY_MODE_PROTECTIVE_STOP:
                    self.safety_mode = SAFETY_MODE_NORMAL
                    return "Protective stop releasing"
                return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking"  # noqa: E501
            if lc in ("close safety popup", "close popup"):
                return "closing safety popup" if "safety" in lc else "closing popup"
            if lc.startswith("popup"):
                return "showing popup"
            if lc == "play":
                if self.program:
                    return "Starting program"
                return "Failed to execute: play"
            if lc == "stop":  # ur_rtde calls it right after stopScript and expects "Stopped"
                self._stop_program()
                return "Stopped"
            if lc == "pause":
                return "Pausing program" if self.program else "Failed to execute: pause"
            if lc in ("quit", "shutdown"):
                return "Disconnected" if lc == "quit" else "Shutting down"
            if lc.startswith("addtolog") or lc.startswith("set user role"):
                return "Added log message" if lc.startswith("addtolog") else "Setting user role"
            # peer-only commands
            if lc == "peer protective stop":
                self.safety_mode = SAFETY_MODE_PROTECTIVE_STOP
                self.stats["protective_stops"] += 1
                self._stop_program()
                return "peer: protective stop"
            if lc == "peer stats":
                return json.dumps(self.snapshot_stats())
            if lc == "peer reset stats":
                self.reset_stats()
                return "peer: stats reset"
        if lc.startswith("peer dump "):
            path = c[len("peer dump ") :].strip()
            try:
                with open(path, "w", encoding="utf-8") as f:
                    json.dump(self.dump(), f)
            except OSError as exc:
                return f"peer: dump failed: {exc}"
            return f"dumped {path}"
        return f"could not understand: '{c}'"

    # ---- script port ------------------------------------------------------------------------
    def _serve_script(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        """Read URScript text; start a program when a top-level ``def NAME():`` … ``end`` is complete."""
        self.log(f"script client {addr}")
        buf = ""
        try:
            while not self.stop_event.is_set():
                chunk = sock.recv(65536)
                if not chunk:
                    break
                buf += chunk.decode(errors="replace")
                while True:
                    name, rest = _complete_program(buf)
                    if name is None:
                        break
                    if self.cfg.save_script:
                        with open(self.cfg.save_script, "w", encoding="utf-8") as f:
                            f.write(buf[: len(buf) - len(rest)])
                    buf = rest
                    with self.lock:
                        self.stats["scripts_uploaded"] += 1
                    self.start_program(name)
        except OSError:
            pass
        finally:
            _close(sock)

    def serve_forever(self) -> None:
        try:
            while not self.stop_event.wait(0.2):
                pass
        finally:
            self.stop()
            if self.cfg.log_path:
                with open(self.cfg.log_path, "w", encoding="utf-8") as f:
                    json.dump(self.dump(), f)


_REGISTER_TABLES = (
    ("output_int_register_", "out_int"),
    ("output_double_register_", "out_double"),
    ("input_int_register_", "in_int"),
    ("input_double_register_", "in_double"),
)


def _field_source(name: str) -> tuple[str, int]:
    """Where an output field's value comes from: (key in the values dict, index or -1)."""
    for prefix, table in _REGISTER_TABLES:
        if name.startswith(prefix):
            return table, int(name[len(prefix) :])
    return name, -1


def _pack_recipe(recipe: _Recipe, values: dict[str, Any]) -> bytes:
    """One output data payload: recipe id + the fields in recipe order (unmodelled fields are 0)."""
    flat: list[Any] = [recipe.rid]
    for (key, idx), typ in zip(recipe.sources, recipe.types, strict=True):
        v = values.get(key)
        if idx >= 0 and v is not None:
            v = v[idx]
        if typ.startswith("VECTOR"):
            flat.extend(v if v is not None else [0] * int(TYPE_FORMATS[typ][0]))
        else:
            flat.append(v if v is not None else 0)
    return recipe.fmt.pack(*flat)


def _complete_program(buf: str) -> tuple[str | None, str]:
    """The name of the first complete top-level program in ``buf`` and the text after it."""
    lines = buf.split("\n")
    name = None
    for i, line in enumerate(lines):
        if name is None and line.startswith("def ") and line.rstrip().endswith(":"):
            name = line[4:].split("(")[0].strip()
        elif name is not None and line.rstrip() == "end" and i < len(lines) - 1:
            return name, "\n".join(lines[i + 1 :])
    return None, buf


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        try:
            chunk = sock.recv(n - len(buf))
        except OSError:
            return None
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _close(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    sock.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="workstation peers ur",
        description=(
            "A protocol-level stand-in for a UR controller, for tests and demos without hardware: "
            "RTDE on 30004, the dashboard on 29999 and the script port 30003, enough for ur_rtde 1.6.5's "
            "receive and control interfaces (servoJ following with a simple servo model, the RTDE watchdog). "
            "It is NOT a simulator of the real controller or of its safety system: a protective stop happens "
            "only when injected with the peer-only dashboard command 'peer protective stop'. "
            "Peer-only dashboard commands: 'peer protective stop', 'peer stats' (JSON), 'peer dump PATH', "
            "'peer reset stats'."
        ),
    )
    p.add_argument("--host", default="127.0.0.2", help="address to bind (default 127.0.0.2; ports are fixed)")
    p.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default="e-series",
        help="cb3: software 3.15, 125 Hz; e-series: software 5.11, 500 Hz (default e-series)",
    )
    p.add_argument("--q0", default=None, help="initial joint angles [rad], six comma-separated numbers")
    p.add_argument("--max-joint-speed", type=float, default=3.15, help="servo speed limit per joint [rad/s]")
    p.add_argument("--max-trajectory", type=int, default=200_000, help="cap on stored trajectory rows")
    p.add_argument("--log", default="", help="write counters and trajectory as JSON here on exit")
    p.add_argument("--verbose", action="store_true", help="print protocol events to stderr")
    p.add_argument("--save-script", default="", help="write the last uploaded program (URScript) to this file")
    p.add_argument("--cpu", type=int, default=None, metavar="N", help="pin the peer to CPU N (default: not pinned)")
    p.add_argument(
        "--idle-poll",
        action="store_true",
        help="keep the peer's CPU from idling, as a real controller's would not (virtual machines wake idle "
        "CPUs late; pins to the first CPU without --cpu)",
    )
    return p


def main(argv: list[str]) -> int:
    """Run the peer until SIGTERM / SIGINT. Prints ``ready HOST`` on stdout once the ports are bound."""
    args = build_parser().parse_args(argv)
    q0 = PeerConfig.q0_rad
    if args.q0:
        vals = tuple(float(v) for v in args.q0.split(","))
        if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
            print("error: --q0 needs six finite numbers", file=sys.stderr)
            return 2
        q0 = vals
    cfg = PeerConfig(
        host=args.host,
        controller=args.controller,
        q0_rad=q0,
        max_joint_speed_rad_s=args.max_joint_speed,
        max_trajectory=args.max_trajectory,
        log_path=args.log,
        verbose=args.verbose,
        save_script=args.save_script,
    )
    poller = None
    if args.cpu is not None or args.idle_poll:
        from workstation.core.realtime import IdlePoller, available_cpus, pin_to_cpu

        cpu = available_cpus()[0] if args.cpu is None else args.cpu
        try:
            pin_to_cpu(cpu)
        except ValueError as exc:
            print(f"error: --cpu: {exc}", file=sys.stderr)
            return 2
        if args.idle_poll:
            poller = IdlePoller(cpu)  # from the main thread, which lives as long as the peer
            poller.start()
    sys.setswitchinterval(0.0002)  # hand the GIL to a waking tick/socket thread quickly (default 5 ms)
    # All threads (they inherit it) under SCHED_FIFO where permitted, so that a busy machine delays
    # neither the controller tick nor the reading of inputs (a late reader would trip the watchdog).
    fifo = try_fifo(20).startswith("SCHED_FIFO")
    peer = UrPeer(cfg)
    try:
        peer.start()
    except OSError as exc:
        print(f"error: cannot bind {cfg.host}: {exc}", file=sys.stderr)
        peer.stop()
        return 1
    gc.collect()
    gc.freeze()  # the start-up heap out of later full collections (they would stall the tick)

    def _term(signum: int, frame: object) -> None:
        peer.stop_event.set()

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    print(f"ready {cfg.host} {cfg.controller} {cfg.rate_hz:g} Hz{' SCHED_FIFO' if fifo else ''}", flush=True)
    try:
        peer.serve_forever()
    finally:
        if poller is not None:
            poller.stop()
    return 0
