"""The UR peer's controller model: robot state, registers, the control script, the servo, counters.

One ``tick`` is one pass of the controller at ``rate_hz``: the emulated ur_rtde control script
reads the command register (servoJ, servoStop, setWatchdog, protective stop, stop), the RTDE watchdog may stop the
program, and the joints move toward the servo target under a speed limit. The RTDE, dashboard
and script ports change this state under ``lock``; see docs/ur-peer.md for the rules.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from workstation.hardware.ur_protocol import (
    CMD_NONE,
    CMD_PROTECTIVE_STOP,
    CMD_SERVO_STOP,
    CMD_SERVOJ,
    CMD_SET_WATCHDOG,
    CMD_STOP_SCRIPT,
    N_REGISTERS,
    REALTIME_COMMANDS,
    ROBOT_MODE_POWER_ON,
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_MODE_NORMAL,
    SAFETY_MODE_PROTECTIVE_STOP,
    SCRIPT_DONE,
    SCRIPT_READY,
)

#: A controller cycle this late [s] means the peer's process was not running (``UrController.tick``).
STALL_S = 0.02

CONTROLLERS = {
    "cb3": ((3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Aug 16 2021)"),
    "e-series": ((5, 11, 0, 108249), "URSoftware 5.11.0.108249 (Mar 03 2021)"),
}
"""Emulated controller kinds → (software version, dashboard ``PolyscopeVersion`` reply)."""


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


class UrController:
    """The emulated controller's state and its tick. All state is guarded by ``lock``."""

    def __init__(self, cfg: PeerConfig) -> None:
        self.cfg = cfg
        self.period_s = 1.0 / cfg.rate_hz
        self.lock = threading.RLock()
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
        # script emulation
        self.executing_cmd = False
        self.servoing = False
        self.servo_target: list[float] | None = None
        self.watchdog_hz = 0.0
        self.last_kick_s = 0.0
        self._last_tick_s: float | None = None  # the last controller cycle (tick) [s]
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
            # Rows are tuples of numbers, which the garbage collector stops tracking: rows holding
            # lists would make every full collection walk them all and stall the tick.
            self.trajectory: list[tuple[float, tuple[float, ...], int]] = []
            self.servoj_log: list[tuple[float, tuple[float, ...], float]] = []
            self.command_log: list[tuple[float, int]] = []  # (arrival, command) at each change of input_int_register_0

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
            commands = list(self.command_log)
        out["trajectory"] = [{"t": t, "q": list(q), "seq": s} for t, q, s in traj]
        out["servoj"] = [{"t": t, "q": list(q), "dt": dt} for t, q, dt in servoj]
        out["command_log"] = [{"t": t, "cmd": cmd} for t, cmd in commands]
        return out

    def log(self, msg: str) -> None:
        if self.cfg.verbose:
            print(f"[ur-peer {time.monotonic() - self.t0:9.3f}] {msg}", file=sys.stderr, flush=True)

    # ---- inputs -----------------------------------------------------------------------------
    def write_inputs(self, now: float, rid: int, names: list[str], values: tuple[Any, ...]) -> None:
        """An input data package of recipe ``rid`` arrived at ``now``: write its registers."""
        with self.lock:
            for name, value in zip(names, values, strict=True):
                if name.startswith("input_int_register_"):
                    self.in_int[int(name[19:])] = int(value)
                elif name.startswith("input_double_register_"):
                    self.in_double[int(name[22:])] = float(value)
            if "input_int_register_0" in names:
                cmd = self.in_int[0]
                changed = not self.command_log or self.command_log[-1][1] != cmd
                if changed and len(self.command_log) < self.cfg.max_trajectory:
                    self.command_log.append((now, cmd))
                self.last_kick_s = now
                key = f"{rid}:{self.in_int[0]}"
                ip = self.stats["input_packages"]
                ip[key] = ip.get(key, 0) + 1
            if self.program and self.in_int[0] == CMD_SERVOJ and "input_double_register_10" in names:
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
    def tick(self, now: float) -> None:
        """One controller cycle at ``now`` (lock held): script, servo, trajectory row.

        A cycle more than ``STALL_S`` after the last one means this process was not running (a
        shared machine): inputs sent meanwhile may still be unread in its sockets, so that time is
        not counted against the watchdog (a real controller's clock runs on its own CPU)."""
        last = self._last_tick_s
        if last is not None and now - last > STALL_S:
            self.last_kick_s += now - last
        self._last_tick_s = now
        self._script_step(now)
        self._servo_step(now)
        if self.program and len(self.trajectory) < self.cfg.max_trajectory:
            self.trajectory.append((now, tuple(self.q), self.servo_seq))

    def _script_step(self, now: float) -> None:
        """One pass of the control script's main loop (lock held)."""
        if not self.program:
            return
        if self.watchdog_hz > 0 and now - self.last_kick_s > 1.0 / self.watchdog_hz:
            self.log(f"watchdog: no input for {now - self.last_kick_s:.4f} s > 1/{self.watchdog_hz} Hz: stop")
            self.stats["watchdog_stops"].append({"t": now, "quiet_s": now - self.last_kick_s})
            self.stop_program()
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
                self.stop_program()
                return
            elif cmd == CMD_PROTECTIVE_STOP:  # the script's protective_stop(): the program stops with it
                self.log("protective stop requested by the script")
                self.protective_stop()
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

    # ---- program ----------------------------------------------------------------------------
    def stop_program(self) -> None:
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
        """Run the program ``name`` (a new upload replaces the running one), if the robot allows it."""
        with self.lock:
            if self.robot_mode != ROBOT_MODE_RUNNING or self.safety_mode != SAFETY_MODE_NORMAL:
                self.log(f"program {name} not started: robot mode {self.robot_mode}, safety mode {self.safety_mode}")
                return
            self.stop_program()
            self.program = name
            self.runtime_state = RUNTIME_PLAYING
            self.out_int[0] = SCRIPT_READY
            self.log(f"program {name} playing")

    def protective_stop(self) -> None:
        """Enter a protective stop (lock held): the program stops, the arm halts."""
        self.safety_mode = SAFETY_MODE_PROTECTIVE_STOP
        self.stats["protective_stops"] += 1
        self.stop_program()

    # ---- outputs ----------------------------------------------------------------------------
    def output_values(self, now: float) -> dict[str, Any]:
        """Values of all output fields the peer models (lock held); the rest are zeros."""
        prog = bool(self.program)
        robot_bits = (1 if self.robot_mode >= ROBOT_MODE_POWER_ON else 0) | (2 if prog else 0)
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
