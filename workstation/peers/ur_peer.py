"""A protocol-level stand-in for a UR controller: RTDE (30004), dashboard (29999), script port (30003).

For tests and demos without hardware: it speaks the wire formats well enough for ur_rtde 1.6.5's
``RTDEReceiveInterface``, ``RTDEControlInterface`` and ``DashboardClient``. It is **not** a
simulator of the real controller (a simple servo model, no kinematics, no safety system: a
protective stop happens only when injected with the peer-only dashboard command).

``UrPeer`` binds the three ports, serves each client on a thread (RTDE here, the text ports in
``ur_ports``) and runs the controller tick (``ur_controller``), publishing the output recipes.
``main`` is ``workstation peers ur``. What is emulated, the peer-only dashboard commands and the
counters: docs/ur-peer.md.
"""

from __future__ import annotations

import argparse
import functools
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
from typing import Any

from workstation.core import try_fifo
from workstation.hardware.ur_protocol import (
    DASHBOARD_PORT,
    RTDE_CONTROL_PACKAGE_PAUSE,
    RTDE_CONTROL_PACKAGE_SETUP_INPUTS,
    RTDE_CONTROL_PACKAGE_SETUP_OUTPUTS,
    RTDE_CONTROL_PACKAGE_START,
    RTDE_DATA_PACKAGE,
    RTDE_GET_URCONTROL_VERSION,
    RTDE_PORT,
    RTDE_REQUEST_PROTOCOL_VERSION,
    RTDE_TEXT_MESSAGE,
    SCRIPT_PORT,
    TYPE_FORMATS,
    field_type,
)
from workstation.peers.ur_controller import CONTROLLERS, PeerConfig, UrController
from workstation.peers.ur_ports import close_socket, serve_dashboard, serve_script
from workstation.peers.ur_rtde_codec import (
    Recipe,
    RtdeConn,
    pack_recipe,
    package,
    read_package,
    recipe_struct,
    setup_reply,
)


class UrPeer:
    """The stand-in controller: three servers and one controller tick thread.

    All state is guarded by ``controller.lock``; the connection threads write the input registers
    and the tick thread runs the controller (script, servo model, watchdog) and publishes.
    """

    def __init__(self, cfg: PeerConfig) -> None:
        self.cfg = cfg
        self.controller = UrController(cfg)
        self.stop_event = threading.Event()
        self.input_owner: dict[str, RtdeConn] = {}
        self.conns: list[RtdeConn] = []
        self._servers: list[socket.socket] = []
        self._threads: list[threading.Thread] = []

    # ---- servers ----------------------------------------------------------------------------
    def start(self) -> None:
        """Bind the three ports (raises OSError if taken) and start the threads."""
        ctrl, stop = self.controller, self.stop_event
        for port, handler in (
            (RTDE_PORT, self._serve_rtde),
            (DASHBOARD_PORT, functools.partial(serve_dashboard, ctrl, stop)),
            (SCRIPT_PORT, functools.partial(serve_script, ctrl, stop)),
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
        with self.controller.lock:
            conns = list(self.conns)
        for c in conns:
            close_socket(c.sock)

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

    def serve_forever(self) -> None:
        try:
            while not self.stop_event.wait(0.2):
                pass
        finally:
            self.stop()
            if self.cfg.log_path:
                with open(self.cfg.log_path, "w", encoding="utf-8") as f:
                    json.dump(self.controller.dump(), f)

    # ---- RTDE -------------------------------------------------------------------------------
    def _serve_rtde(self, sock: socket.socket, addr: tuple[str, int]) -> None:
        ctrl = self.controller
        conn = RtdeConn(sock, addr)
        with ctrl.lock:
            self.conns.append(conn)
            ctrl.stats["rtde_connections"] += 1
        ctrl.log(f"RTDE client {addr}")
        try:
            while not self.stop_event.is_set():
                pkg = read_package(sock)
                if pkg is None:
                    break
                self._rtde_package(conn, *pkg)
        finally:
            with ctrl.lock:
                conn.closed = True
                if conn in self.conns:
                    self.conns.remove(conn)
                for name in [n for n, c in self.input_owner.items() if c is conn]:
                    del self.input_owner[name]
            close_socket(sock)
            ctrl.log(f"RTDE client {addr} gone")

    def _rtde_package(self, conn: RtdeConn, ptype: int, payload: bytes) -> None:
        ctrl = self.controller
        log = ctrl.log
        if ptype == RTDE_DATA_PACKAGE:
            self._rtde_input(conn, payload)
        elif ptype == RTDE_REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            ok = version in (1, 2)
            if ok:
                conn.protocol = version
            log(f"V {version}")
            conn.send(package(ptype, struct.pack(">B", int(ok))))
        elif ptype == RTDE_GET_URCONTROL_VERSION:
            conn.send(package(ptype, struct.pack(">IIII", *self.cfg.version)))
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
                conn.output = Recipe(1, names, types, recipe_struct(types))
                conn.divider = max(1, round(self.cfg.rate_hz / freq))
            log(f"O {freq} Hz {len(names)} names ok={ok}: {','.join(names)}")
            conn.send(package(ptype, setup_reply(conn.protocol, 1 if ok else 0, types)))
        elif ptype == RTDE_CONTROL_PACKAGE_SETUP_INPUTS:
            names = [n for n in payload.decode().split(",") if n]
            with ctrl.lock:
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
                    conn.inputs[rid] = Recipe(rid, names, types, recipe_struct(types))
            log(f"I id={rid}: {','.join(names)} -> {','.join(types)}")
            conn.send(package(ptype, setup_reply(conn.protocol, rid, types)))
        elif ptype == RTDE_CONTROL_PACKAGE_START:
            conn.started = conn.output is not None or bool(conn.inputs)
            log(f"S -> {conn.started}")
            conn.send(package(ptype, struct.pack(">B", int(conn.started))))
        elif ptype == RTDE_CONTROL_PACKAGE_PAUSE:
            conn.started = False
            conn.send(package(ptype, struct.pack(">B", 1)))
        elif ptype == RTDE_TEXT_MESSAGE:
            log(f"M {payload!r}")
        else:
            log(f"unknown RTDE package type {ptype}")

    def _rtde_input(self, conn: RtdeConn, payload: bytes) -> None:
        now = time.monotonic()
        rid = payload[0]
        recipe = conn.inputs.get(rid)
        if recipe is None or len(payload) != recipe.fmt.size:
            self.controller.log(f"U with unknown recipe {rid} or size {len(payload)}")
            return
        self.controller.write_inputs(now, rid, recipe.names, recipe.fmt.unpack(payload)[1:])

    # ---- controller tick --------------------------------------------------------------------
    def _tick_loop(self) -> None:
        """The controller tick at ``rate_hz`` (SCHED_FIFO if the OS allows it; see ``stats``)."""
        ctrl = self.controller
        ctrl.tick_sched_fifo = os.sched_getscheduler(0) == os.SCHED_FIFO or try_fifo(20).startswith("SCHED_FIFO")
        with ctrl.lock:
            ctrl.stats["tick_sched_fifo"] = ctrl.tick_sched_fifo
        period_s = ctrl.period_s
        tick = 0
        next_t = time.monotonic()
        while not self.stop_event.is_set():
            next_t += period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            late = time.monotonic() - next_t
            if late > ctrl.stats["max_tick_late_s"]:
                ctrl.stats["max_tick_late_s"] = late
            if late > period_s:
                ctrl.stats["late_ticks"] += 1
                if late > 5 * period_s:  # fell far behind (machine busy): do not try to catch up
                    next_t = time.monotonic()
            tick += 1
            with ctrl.lock:
                now = time.monotonic()
                ctrl.tick(now)
                conns = [c for c in self.conns if c.started and c.output is not None and tick % c.divider == 0]
                values = ctrl.output_values(now)
                packages = [(c, package(RTDE_DATA_PACKAGE, pack_recipe(c.output, values))) for c in conns if c.output]
            for c, data in packages:
                if not c.send(data, blocking=False):
                    with ctrl.lock:
                        ctrl.stats["dropped_packages"] += 1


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
    """Run the peer until SIGTERM / SIGINT / SIGHUP. Prints ``ready HOST`` on stdout once the ports are bound."""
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
        from workstation.core import IdlePoller, available_cpus, pin_to_cpu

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
    signal.signal(signal.SIGHUP, _term)  # a closed terminal: stop like Ctrl-C
    print(f"ready {cfg.host} {cfg.controller} {cfg.rate_hz:g} Hz{' SCHED_FIFO' if fifo else ''}", flush=True)
    try:
        peer.serve_forever()
    finally:
        if poller is not None:
            poller.stop()
    return 0
