"""A protocol-level stand-in for the cable drive: a CiA 402 position drive on a python-can bus.

For tests and demos without hardware. :class:`CablePeer` is python-canopen's own ``LocalNode``
(SDO server, NMT slave with a heartbeat producer, EMCY producer, PDOs configured by the master
over SDO) loading the driver's object dictionary (``cia402.eds_path()``), around the drive model
of :mod:`workstation.peers.cable_drive` stepped on a tick thread. The status TPDO goes out on its
event timer (0x1800 sub 5) and whenever the statusword changes (transmission types 254/255), or
on every n-th SYNC (types n = 1..240). The consumer heartbeat (0x1016 sub 1) watches the
master's heartbeat: once one has arrived, a gap longer than the consumer time is a heartbeat
event (EMCY 0x8130) and the drive reacts as 0x6007 says (1 fault, 2 disable voltage, 3 quick
stop). ``main`` is ``workstation peers cable``.

**Peer-only test hooks** (a real drive has none of these): :meth:`CablePeer.inject_fault`
(FAULT with an error code in 0x603F and an EMCY), :meth:`CablePeer.set_silent` (the node stops
talking and listening, as if its cable were unplugged, keeping its state), and on the command
line ``--fault-after S``, ``SIGUSR1`` (inject a fault) and ``SIGUSR2`` (toggle silence).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
from typing import Any

import canopen
from canopen.objectdictionary import ODVariable

from workstation.core import try_fifo
from workstation.hardware import cia402 as c
from workstation.peers.cable_drive import DriveModel, PeerStats

#: A model tick this late [s] means the peer's process was not running (``_check_heartbeat``).
STALL_S = 0.02


class _PeerNetwork(canopen.Network):
    """A network that can go silent: no frames in or out (the test hook for an unplugged cable)."""

    silent = False

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.silent:
            super().notify(can_id, data, timestamp)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if not self.silent:
            super().send_message(can_id, data, remote)


class CablePeer:
    """A CiA 402 position drive on a python-can bus (see the module docstring).

    Args:
        interface: python-can interface ("virtual" in-process, "udp_multicast" across processes).
        channel: the bus channel (a name for "virtual", a multicast group for "udp_multicast").
        node_id: CANopen node id, 1..127.
        port: UDP port for "udp_multicast" (None: python-can's default).
        initial_position_counts: position actual at start [counts].
        supports_csp: advertise cyclic synchronous position in ``0x6502`` (False: like an EPOS2,
            profile position and homing only).
        tick_s: model period [s].
        homing_duration_s: how long a homing run takes [s].
    """

    def __init__(
        self,
        interface: str = "virtual",
        channel: str = "cable",
        node_id: int = 1,
        *,
        port: int | None = None,
        initial_position_counts: int = 0,
        supports_csp: bool = True,
        tick_s: float = 0.001,
        homing_duration_s: float = 0.05,
    ) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node_id must be in 1..127, got {node_id}")
        self.interface = interface
        self.channel = channel
        self.node_id = node_id
        self.port = port
        self.tick_s = tick_s
        bit = c.MODE_SUPPORT_BIT
        self._supported = bit[c.MODE_PROFILE_POSITION] | bit[c.MODE_HOMING]
        if supports_csp:
            self._supported |= bit[c.MODE_CYCLIC_SYNC_POSITION]
        self._lock = threading.RLock()  # guards the model; the tick thread and the notifier share it
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._network: _PeerNetwork | None = None
        self.node: canopen.LocalNode | None = None
        self._model = DriveModel(self._get, initial_position_counts, homing_duration_s)
        self._pdo_dirty = True
        self._hooked_rpdos: set[int] = set()
        self._last_sw_sent: int | None = None
        self._next_tpdo = 0.0
        self._sync_count = 0
        # Consumer heartbeat (0x1016 sub 1): the watched node, its consumer time [s], the last
        # heartbeat's arrival (None: not yet, so not watched yet) and whether the gap was reported.
        self._hb_node: int | None = None
        self._hb_time_s = 0.0
        self._hb_last: float | None = None
        self._hb_lost = False
        self.heartbeat_events = 0
        """Heartbeat events: the master's heartbeat missed for longer than the consumer time."""

    # ----------------------------------------------------------------------------- lifecycle
    def start(self) -> CablePeer:
        """Join the bus, boot (boot-up message, PRE-OPERATIONAL, heartbeat) and start the model."""
        network = _PeerNetwork()
        network.NOTIFIER_CYCLE = 0.1  # prompt shutdown
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.port is not None:
            kwargs["port"] = self.port
        network.connect(**kwargs)
        node = canopen.LocalNode(self.node_id, str(c.eds_path()))
        modes_od = node.object_dictionary[c.SUPPORTED_DRIVE_MODES]
        assert isinstance(modes_od, ODVariable)
        node.data_store.setdefault(c.SUPPORTED_DRIVE_MODES, {})[0] = modes_od.encode_raw(self._supported)
        node.add_read_callback(self._on_read)
        node.add_write_callback(self._on_write)
        network.add_node(node)
        network.subscribe(c.SYNC_COB_ID, self._on_sync)
        self._network, self.node = network, node
        node.nmt.state = "INITIALISING"  # sends the boot-up message
        node.nmt.state = "PRE-OPERATIONAL"  # starts the heartbeat producer (0x1017)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"cable-peer-{self.node_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the model and leave the bus (for the master: the drive is gone)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.node is not None:
            self.node.nmt.stop_heartbeat()
        if self._network is not None:
            self._network.silent = True
            self._network.disconnect()
            self._network = None

    def __enter__(self) -> CablePeer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ peer-only test hooks
    def inject_fault(self, code: int = 0x8611) -> None:
        """Peer-only: go to FAULT with ``code`` in 0x603F (and 0x1001), and send an EMCY."""
        with self._lock:
            self._model.fault(code)
        if self.node is not None and self._network is not None:
            with contextlib.suppress(Exception):  # a silent or closed bus: the statusword still says FAULT
                self.node.emcy.send(code, 0x01)

    def set_silent(self, silent: bool) -> None:
        """Peer-only: stop (or resume) all bus traffic, keeping the drive's state (an unplugged cable)."""
        if self._network is None or self.node is None:
            return
        self._network.silent = silent
        if silent:
            self.node.nmt.stop_heartbeat()
        else:
            self.node.nmt.start_heartbeat(int(self._get(c.PRODUCER_HEARTBEAT_MS)))

    # -------------------------------------------------------------------------- inspection
    @property
    def position_counts(self) -> int:
        """Position actual value (0x6064) [counts]."""
        with self._lock:
            return round(self._model.position)

    @property
    def drive_state(self) -> str:
        """The CiA 402 state name."""
        with self._lock:
            return self._model.state

    @property
    def mode(self) -> int:
        """Mode of operation display (0x6061)."""
        with self._lock:
            return self._model.mode

    def stats(self) -> PeerStats:
        """A snapshot of what the peer has seen (see :class:`~workstation.peers.cable_drive.PeerStats`)."""
        with self._lock:
            return self._model.stats()

    # ---------------------------------------------------------------------------- internals
    def _get(self, index: int, subindex: int = 0) -> int:
        assert self.node is not None
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, ODVariable):
            obj = obj[subindex]
        return int(obj.decode_raw(self.node.get_data(index, subindex)))

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        """SDO reads and TPDO contents: the model's live values (None: the stored value)."""
        with self._lock:
            m = self._model
            if index == c.STATUSWORD:
                return m.statusword()
            if index == c.POSITION_ACTUAL:
                return round(m.position)
            if index == c.MODES_OF_OPERATION_DISPLAY:
                return m.mode
            if index == c.ERROR_CODE:
                return m.error_code
            if index == c.ERROR_REGISTER:
                return 0x01 if m.error_code else 0
            if index == c.VELOCITY_ACTUAL:
                return round(m.speed)
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """SDO writes (called before the value is stored)."""
        if 0x1400 <= index <= 0x1BFF:  # PDO communication and mapping parameters
            self._pdo_dirty = True
            return
        value = int(od.decode_raw(data))
        if index == c.CONSUMER_HEARTBEAT and subindex == 1:
            self._watch_heartbeat(value >> 16 & 0x7F, value & 0xFFFF)
            return
        if index == c.MODES_OF_OPERATION and value != 0:
            bit = c.MODE_SUPPORT_BIT.get(value, 0)
            if not bit & self._supported:
                raise canopen.SdoAbortedError(0x06090030)  # value range of parameter exceeded
        self._apply(index, value)

    def _watch_heartbeat(self, node_id: int, time_ms: int) -> None:
        """A write of 0x1016 sub 1: watch ``node_id``'s heartbeat with ``time_ms`` (0 or node 0: off)."""
        assert self._network is not None
        with self._lock:
            if self._hb_node is not None:
                with contextlib.suppress(KeyError, ValueError):
                    self._network.unsubscribe(c.HEARTBEAT_COB_BASE + self._hb_node, self._on_master_heartbeat)
            on = node_id != 0 and time_ms != 0
            self._hb_node = node_id if on else None
            self._hb_time_s = time_ms / 1000.0
            self._hb_last, self._hb_lost = None, False
            if on:
                self._network.subscribe(c.HEARTBEAT_COB_BASE + node_id, self._on_master_heartbeat)

    def _on_master_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """The watched node's heartbeat (notifier thread): monitoring starts with the first one."""
        with self._lock:
            self._hb_last = time.monotonic()
            self._hb_lost = False

    def _check_heartbeat(self, now: float, dt: float = 0.0) -> None:
        """Tick: a heartbeat gap beyond the consumer time is a heartbeat event: EMCY 0x8130 and the
        abort connection option 0x6007 (the model's reaction), once per gap.

        A tick ``dt`` [s] after the last one, more than ``STALL_S`` late, means this process was not
        running (a shared machine): the heartbeats meanwhile may still be unread in its socket, so
        that time is not counted against the master (a real drive's timer runs on its own CPU)."""
        with self._lock:
            if self._hb_last is not None and dt > STALL_S:
                self._hb_last += dt - self.tick_s
            if self._hb_last is None or self._hb_lost or now - self._hb_last <= self._hb_time_s:
                return
            self._hb_lost = True
            self.heartbeat_events += 1
            option = self._get(c.ABORT_CONNECTION_OPTION)
            if option == c.ABORT_FAULT:
                self._model.fault(c.EMCY_HEARTBEAT)
            elif option == c.ABORT_DISABLE_VOLTAGE:
                self._model.disable_voltage()
            elif option == c.ABORT_QUICK_STOP:
                self._model.quick_stop()
        if self.node is not None:
            with contextlib.suppress(Exception):  # a silent or closed bus
                self.node.emcy.send(c.EMCY_HEARTBEAT, 0x10)  # error register bit 4: communication

    def _on_rpdo(self, pdo_map: Any) -> None:
        """An RPDO arrived: store its objects, then act on them (the controlword last)."""
        assert self.node is not None
        values = [(var.index, var.subindex, int(var.raw), var.od) for var in pdo_map]
        for index, subindex, value, od in values:
            self.node.data_store.setdefault(index, {})[subindex] = od.encode_raw(value)
        # The target first (a profile-position edge in the same frame latches it), then the
        # controlword, then a cyclic synchronous target (so the frame's halt bit applies to it).
        with self._lock:
            for index, _sub, value, _od in sorted(values, key=lambda v: v[0] == c.CONTROLWORD):
                self._apply(index, value, defer_csp=True)
            if any(v[0] == c.TARGET_POSITION for v in values):
                self._model.apply_csp_target()

    def _apply(self, index: int, value: int, defer_csp: bool = False) -> None:
        with self._lock:
            if index == c.CONTROLWORD:
                self._model.controlword(value)
            elif index == c.TARGET_POSITION:
                self._model.set_target(value, defer_csp)
            elif index == c.MODES_OF_OPERATION:
                self._model.set_mode(value)

    def _reload_pdos(self) -> None:
        assert self.node is not None
        self.node.tpdo.read()
        self.node.rpdo.read()
        network = self.node.network
        for tx_map in self.node.tpdo.map.values():  # type: ignore[union-attr]
            # Our own TPDOs come back on buses that echo (udp_multicast): do not listen to them.
            if tx_map.cob_id is not None and tx_map.on_message in network.subscribers.get(tx_map.cob_id, []):
                network.unsubscribe(tx_map.cob_id, tx_map.on_message)
        for pdo_map in self.node.rpdo.map.values():  # type: ignore[union-attr]
            if id(pdo_map) not in self._hooked_rpdos:
                pdo_map.add_callback(self._on_rpdo)
                self._hooked_rpdos.add(id(pdo_map))

    def _run(self) -> None:
        last = time.monotonic()
        next_tick = last
        while not self._stop.is_set():
            next_tick += self.tick_s
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_tick = time.monotonic()
            now = time.monotonic()
            dt, last = now - last, now
            try:
                self._tick(now, dt)
            except Exception as exc:  # keep the drive alive; a test will see the effect
                print(f"cable peer: tick error: {type(exc).__name__}: {exc}", file=sys.stderr)

    def _tick(self, now: float, dt: float) -> None:
        assert self.node is not None and self._network is not None
        operational = self.node.nmt.state == "OPERATIONAL"
        if self._pdo_dirty and operational:
            self._pdo_dirty = False
            self._reload_pdos()
        self._check_heartbeat(now, dt)  # a drive watches its master even when unplugged or pre-operational
        with self._lock:
            self._model.move(now, dt)
            sw = self._model.statusword()
        if not operational or self._network.silent:
            self._last_sw_sent = None
            return
        for pdo_map in self.node.tpdo.map.values():  # type: ignore[union-attr]
            if not pdo_map.enabled or pdo_map.trans_type is None or pdo_map.trans_type < 254:
                continue
            timer_s = (pdo_map.event_timer or 0) / 1000.0
            due = timer_s > 0 and now >= self._next_tpdo
            if due or sw != self._last_sw_sent:
                if due:
                    self._next_tpdo += timer_s
                    if self._next_tpdo < now:  # fell behind (a stall): no burst, resume the period from now
                        self._next_tpdo = now + timer_s
                self._send_tpdo(pdo_map)
                self._last_sw_sent = sw

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """SYNC (notifier thread): send the TPDOs of transmission type n = 1..240 on every n-th SYNC."""
        if self.node is None or self.node.nmt.state != "OPERATIONAL" or self._pdo_dirty:
            return
        self._sync_count += 1
        for pdo_map in self.node.tpdo.map.values():  # type: ignore[union-attr]
            n = pdo_map.trans_type
            if pdo_map.enabled and n is not None and 1 <= n <= 240 and self._sync_count % n == 0:
                self._send_tpdo(pdo_map)

    def _send_tpdo(self, pdo_map: Any) -> None:
        with self._lock:  # the tick thread and SYNC (notifier thread) both send
            for var in pdo_map:
                value = self._on_read(var.index, var.subindex, var.od)
                var.raw = value if value is not None else self._get(var.index, var.subindex)
            pdo_map.transmit()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="workstation peers cable",
        description=(
            "Protocol-level stand-in for the cable motor's CiA 402 drive, for tests and demos without "
            "hardware: python-canopen's LocalNode (SDO server, NMT + heartbeat, PDOs) with a simple drive "
            "model (profile position, cyclic synchronous position, homing 35/37, a speed limit). "
            "It is not a motor simulation and not a safety device."
        ),
    )
    p.add_argument("--interface", default="udp_multicast", help="python-can interface (default udp_multicast)")
    p.add_argument("--channel", default="239.74.163.2", help="bus channel; a multicast group for udp_multicast")
    p.add_argument("--port", type=int, default=None, help="UDP port for udp_multicast (default python-can's 43113)")
    p.add_argument("--node-id", type=int, default=1, help="CANopen node id 1..127 (default 1)")
    p.add_argument("--initial-position", type=int, default=0, help="position actual at start [counts]")
    p.add_argument("--no-csp", action="store_true", help="advertise no cyclic synchronous position (like an EPOS2)")
    p.add_argument("--tick-ms", type=float, default=1.0, help="drive model period [ms] (default 1)")
    p.add_argument("--fault-after", type=float, default=None, metavar="S", help="peer-only: fault S s after start")
    p.add_argument("--fault-code", type=lambda s: int(s, 0), default=0x8611, help="error code of injected faults")
    p.add_argument(
        "--duration", type=float, default=None, metavar="S", help="exit after S s (default: run until killed)"
    )
    p.epilog = (
        "Peer-only test hooks: SIGUSR1 injects a fault (--fault-code), SIGUSR2 toggles silence (the node stops "
        "talking and listening, as if unplugged). SIGTERM/SIGINT/SIGHUP exit and print a JSON summary line."
    )
    return p


def main(argv: list[str]) -> int:
    """``workstation peers cable ...``: run the peer until killed (or ``--duration``)."""
    args = build_parser().parse_args(argv)
    if not 1 <= args.node_id <= 127:
        print(f"error: --node-id must be in 1..127, got {args.node_id}", file=sys.stderr)
        return 2
    peer = CablePeer(
        args.interface,
        args.channel,
        args.node_id,
        port=args.port,
        initial_position_counts=args.initial_position,
        supports_csp=not args.no_csp,
        tick_s=args.tick_ms / 1000.0,
    )
    done = threading.Event()
    silent = [False]

    def _toggle_silence() -> None:
        silent[0] = not silent[0]
        peer.set_silent(silent[0])

    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGHUP, lambda *_: done.set())  # a closed terminal: stop like Ctrl-C
    signal.signal(signal.SIGUSR1, lambda *_: peer.inject_fault(args.fault_code))
    signal.signal(signal.SIGUSR2, lambda *_: _toggle_silence())
    sys.setswitchinterval(0.0002)  # hand the GIL to a waking tick/socket thread quickly (default 5 ms)
    # All threads (they inherit it) under SCHED_FIFO where permitted, as the UR peer: a real drive
    # runs on its own CPU, so a busy machine must delay neither its status frames nor its reading
    # of the master's heartbeat (a late reader would quick-stop the drive for nothing).
    try_fifo(20)
    try:
        peer.start()
    except Exception as exc:  # one line for the user
        print(f"error: cannot join the bus ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 1
    t0 = time.monotonic()
    print(f"cable peer ready: node {args.node_id} on {args.interface} {args.channel}", flush=True)
    fault_done = args.fault_after is None
    try:
        while not done.is_set():
            elapsed = time.monotonic() - t0
            if not fault_done and elapsed >= args.fault_after:
                peer.inject_fault(args.fault_code)
                fault_done = True
            if args.duration is not None and elapsed >= args.duration:
                break
            done.wait(0.02)
    finally:
        peer.stop()
        s = peer.stats()
        summary = {
            "position_counts": peer.position_counts,
            "targets_acted_on": s.targets_acted_on,
            "min_target_counts": s.min_target_counts,
            "max_target_counts": s.max_target_counts,
            "last_target_counts": s.last_target_counts,
            "max_speed_counts_s": s.max_speed_counts_s,
            "drive_state": peer.drive_state,
            "quick_stops": s.quick_stops,
            "heartbeat_events": peer.heartbeat_events,
        }
        print(json.dumps(summary), flush=True)
    return 0
