"""The UR peer's text ports: the dashboard server (29999) and the script port (30003).

Each serves one client connection on its own thread and acts on a ``UrController``. The
dashboard answers one line per command line, including the peer-only ``peer ...`` commands; the
script port starts a program once a complete top-level ``def NAME():`` … ``end`` has arrived.
"""

from __future__ import annotations

import contextlib
import json
import socket
import threading

from workstation.hardware.ur_protocol import (
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    ROBOT_MODES,
    SAFETY_MODE_NORMAL,
    SAFETY_MODE_PROTECTIVE_STOP,
    SAFETY_MODES,
)
from workstation.peers.ur_controller import CONTROLLERS, UrController


def close_socket(sock: socket.socket) -> None:
    """Shut down both directions and close, ignoring errors."""
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    sock.close()


# ---- dashboard ------------------------------------------------------------------------------
def serve_dashboard(ctrl: UrController, stop: threading.Event, sock: socket.socket, addr: tuple[str, int]) -> None:
    """A welcome line, then one reply line per command line until ``quit``, EOF or ``stop``."""
    ctrl.log(f"dashboard client {addr}")
    try:
        sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buf = b""
        while not stop.is_set():
            chunk = sock.recv(4096)
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                cmd = line.decode(errors="replace").strip()
                reply = dashboard_reply(ctrl, cmd)
                ctrl.log(f"dashboard {cmd!r} -> {reply!r}")
                sock.sendall(reply.encode() + b"\n")
                if cmd == "quit":
                    return
    except OSError:
        pass
    finally:
        close_socket(sock)


def _dashboard_name(names: dict[int, str], code: int) -> str:
    """The dashboard's name of a mode code (upper case), or the number if not listed."""
    return names[code].upper() if code in names else str(code)


def dashboard_reply(ctrl: UrController, cmd: str) -> str:
    """The reply line to one dashboard command (without the newline)."""
    c = cmd.strip()
    lc = c.lower()
    with ctrl.lock:
        if lc == "polyscopeversion":
            return CONTROLLERS[ctrl.cfg.controller][1]
        if lc == "version":
            return ".".join(map(str, ctrl.cfg.version))
        if lc == "get serial number":
            return "20000000001"
        if lc == "get robot model":
            return "UR5"
        if lc == "is in remote control":
            return "true" if ctrl.remote_control else "false"
        if lc == "robotmode":
            return f"Robotmode: {_dashboard_name(ROBOT_MODES, ctrl.robot_mode)}"
        if lc == "safetymode":
            return f"Safetymode: {_dashboard_name(SAFETY_MODES, ctrl.safety_mode)}"
        if lc == "safetystatus":
            return f"Safetystatus: {_dashboard_name(SAFETY_MODES, ctrl.safety_mode)}"
        if lc == "programstate":
            state = "PLAYING" if ctrl.program else "STOPPED"
            return f"{state} {ctrl.program or '<unnamed>'}"
        if lc == "running":
            return f"Program running: {'true' if ctrl.program else 'false'}"
        if lc == "power on":
            if ctrl.robot_mode == ROBOT_MODE_POWER_OFF:
                ctrl.robot_mode = ROBOT_MODE_IDLE
            return "Powering on"
        if lc == "power off":
            ctrl.stop_program()
            ctrl.robot_mode = ROBOT_MODE_POWER_OFF
            return "Powering off"
        if lc == "brake release":
            if ctrl.robot_mode != ROBOT_MODE_POWER_OFF:
                ctrl.robot_mode = ROBOT_MODE_RUNNING
            return "Brake releasing"
        if lc == "unlock protective stop":
            if ctrl.safety_mode == SAFETY_MODE_PROTECTIVE_STOP:
                ctrl.safety_mode = SAFETY_MODE_NORMAL
                return "Protective stop releasing"
            return "Cannot unlock protective stop until 5s after occurrence. Always inspect cause of protective stop before unlocking"  # noqa: E501
        if lc in ("close safety popup", "close popup"):
            return "closing safety popup" if "safety" in lc else "closing popup"
        if lc.startswith("popup"):
            return "showing popup"
        if lc == "play":
            if ctrl.program:
                return "Starting program"
            return "Failed to execute: play"
        if lc == "stop":  # ur_rtde calls it right after stopScript and expects "Stopped"
            ctrl.stop_program()
            return "Stopped"
        if lc == "pause":
            return "Pausing program" if ctrl.program else "Failed to execute: pause"
        if lc in ("quit", "shutdown"):
            return "Disconnected" if lc == "quit" else "Shutting down"
        if lc.startswith("addtolog") or lc.startswith("set user role"):
            return "Added log message" if lc.startswith("addtolog") else "Setting user role"
        # peer-only commands
        if lc == "peer protective stop":
            ctrl.protective_stop()
            return "peer: protective stop"
        if lc == "peer stats":
            return json.dumps(ctrl.snapshot_stats())
        if lc == "peer reset stats":
            ctrl.reset_stats()
            return "peer: stats reset"
    if lc.startswith("peer dump "):
        path = c[len("peer dump ") :].strip()
        try:
            with open(path, "w", encoding="utf-8") as f:
                json.dump(ctrl.dump(), f)
        except OSError as exc:
            return f"peer: dump failed: {exc}"
        return f"dumped {path}"
    return f"could not understand: '{c}'"


# ---- script port ----------------------------------------------------------------------------
def serve_script(ctrl: UrController, stop: threading.Event, sock: socket.socket, addr: tuple[str, int]) -> None:
    """Read URScript text; start a program when a top-level ``def NAME():`` … ``end`` is complete."""
    ctrl.log(f"script client {addr}")
    buf = ""
    try:
        while not stop.is_set():
            chunk = sock.recv(65536)
            if not chunk:
                break
            buf += chunk.decode(errors="replace")
            while True:
                name, rest = complete_program(buf)
                if name is None:
                    break
                if ctrl.cfg.save_script:
                    with open(ctrl.cfg.save_script, "w", encoding="utf-8") as f:
                        f.write(buf[: len(buf) - len(rest)])
                buf = rest
                with ctrl.lock:
                    ctrl.stats["scripts_uploaded"] += 1
                ctrl.start_program(name)
    except OSError:
        pass
    finally:
        close_socket(sock)


def complete_program(buf: str) -> tuple[str | None, str]:
    """The name of the first complete top-level program in ``buf`` and the text after it."""
    lines = buf.split("\n")
    name = None
    for i, line in enumerate(lines):
        if name is None and line.startswith("def ") and line.rstrip().endswith(":"):
            name = line[4:].split("(")[0].strip()
        elif name is not None and line.rstrip() == "end" and i < len(lines) - 1:
            return name, "\n".join(lines[i + 1 :])
    return None, buf
