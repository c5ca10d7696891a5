"""The cable motor over CANopen CiA 402 (python-canopen over python-can): Maxon EPOS-class drives.

Scaling: the drive counts encoder edges at the motor; the cable moves ``lead_m_per_rev`` per
gearbox output revolution, so

    counts_per_m = encoder_counts_per_rev × quadrature × gear_ratio ÷ lead_m_per_rev
    target_counts = offset_counts + round(q_m × counts_per_m),   q_m ∈ [0, max_position_m]

with ``offset_counts`` the drive position that means "straight snake" (see *zeroing*).

What :meth:`CanopenCable.connect` does (it blocks, ≤ ~``connect_timeout_s`` + a few SDO round
trips): open the bus; find the node by an SDO read of the device type (must be CiA 402);
set the heartbeat producer (0x1017) and wait for a heartbeat; NMT PRE-OPERATIONAL; read the
supported drive modes (0x6502) and choose the position mode; map the PDOs over SDO

- TPDO1: statusword 0x6041 + position actual 0x6064 + mode display 0x6061, transmission type 255
  with an event timer (0x1800 sub 5; without it the master never sees a steady status), or,
  with ``status_trigger="sync"`` for drives without an event timer, type 1 on a SYNC the
  driver produces;
- RPDO1: controlword 0x6040 + target position 0x607A, transmission type 255;

write the profile limits (0x607F/0x6081/0x6083/0x6084, in the drive's velocity unit); NMT
OPERATIONAL; clear a pending fault; zero; enable (CiA 402 state machine to OPERATION ENABLED);
write the software position limits 0x607D = offset + [0, max] counts (a third range check, in
the drive). Because controlword and target share RPDO1, the driver always sets the PDO's target
copy to the measured position before any state change, so a controlword never re-sends a stale
target.

Position modes (``position_mode``): "auto" takes cyclic synchronous position (mode 8) when
0x6502 offers it, otherwise profile position (mode 1; an EPOS2 has no CSP).

- CSP: every command is one RPDO (controlword 0x000F, target) applied on arrival. The RPDO is
  asynchronous (type 255); a drive that only takes CSP set-points on SYNC needs "pp".
- PP: every new target is two RPDOs, (0x002F, target) then (0x003F, target): the rising edge of
  bit 4 ("new set-point") latches the target and bit 5 ("change set immediately") replaces the
  running move, so the drive's profile generator follows the stream within its velocity and
  acceleration limits.

Zeroing (``zero``): "current" (default) — the position measured when the drive reaches
OPERATION ENABLED at ``connect()`` is 0 m, so the snake must be straight then; a fault reset
or a reconnect to a drive that kept running keeps that zero, but a drive that restarted has
lost it and ``reset()`` refuses (FAULT) until ``connect()`` is called again. "homing" — CiA 402
homing mode with ``homing_method`` (default 37: the current position is the home position);
the drive's own zero after homing is straight (offset 0); a restarted drive is homed again.

Range: ``command()`` clamps finite targets into [0, max_position_m] (a QP overshoot by
rounding is normal and the clamped value is safe; ``clamped_commands`` counts them); a
non-finite target is never sent: it latches FAULT and halts the drive.

Threads: the python-can notifier (status frames, heartbeats, EMCY), a sender thread
(``command()`` only leaves the latest target in a one-slot mailbox that the sender polls every
1 ms while streaming, so it never waits for the bus nor makes a system call) and a supervisor
(every 10 ms: latches link faults, reads the error code 0x603F over SDO after a drive fault).
``state()``, ``command()`` and ``hold()`` may be called from the loop's thread while the
others run; ``connect()``, ``reset()`` and ``close()`` block and belong to one control thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import canopen
from canopen.nmt import NmtError
from canopen.profiles.p402 import BaseNode402

from workstation.hardware import cia402 as c
from workstation.hardware.base import CableState, LinkState

log = logging.getLogger(__name__)

INTERFACES = ("socketcan", "pcan", "socketcand", "udp_multicast", "virtual")
ZERO_METHODS = ("current", "homing")
STATUS_TRIGGERS = ("event_timer", "sync")
POSITION_MODES = ("auto", "csp", "pp")
VELOCITY_UNITS = ("counts_per_s", "rpm")
_INT32_MAX = 2**31 - 1
_HALT = object()  # mailbox item: halt the drive where it is


class CableError(Exception):
    """The cable drive could not be brought up (the reason becomes the FAULT text)."""


@dataclass(frozen=True, slots=True)
class CableConfig:
    """Settings of the CANopen cable drive. Checked on construction (ValueError naming the field).

    Attributes:
        interface: python-can interface: "socketcan", "pcan", "socketcand", "udp_multicast", "virtual".
        channel: interface channel ("can0", "PCAN_USBBUS1", a multicast group, a virtual bus name).
        bitrate: CAN bitrate [bit/s] (passed to interfaces that set it, e.g. pcan; socketcan's is set by ``ip link``).
        host: socketcand server host (required for "socketcand").
        port: socketcand TCP port (required for "socketcand") or the udp_multicast UDP port (optional).
        node_id: CANopen node id of the drive, 1..127.
        encoder_counts_per_rev: encoder lines per motor revolution (512 on the lab's EPOS2 motors).
        quadrature: edges counted per line (4).
        gear_ratio: motor revolutions per gearbox output revolution (24).
        lead_m_per_rev: cable travel per gearbox output revolution [m]. The default 0.001 (1 mm, a
            fine lead screw) is a placeholder: set it to the real screw lead, or π × diameter of
            the capstan/pulley, before driving the real snake.
        max_position_m: cable range upper bound [m] (range is 0..max; 0 = straight snake).
        max_speed_m_s: drive profile velocity / max profile velocity [m/s].
        max_accel_m_s2: drive profile acceleration and deceleration [m/s²].
        position_mode: "auto" (CSP if the drive offers it, else PP), "csp" or "pp".
        zero: "current" (position at enable = 0) or "homing" (CiA 402 homing, ``homing_method``).
        homing_method: CiA 402 homing method (0x6098): 37 "current position" (CiA 402-2; an EPOS2
            numbers it 35), 17/18 negative/positive limit switch, -3/-4 mechanical limit (Maxon).
            The peer models 35 and 37 only.
        homing_timeout_s: how long homing may take [s].
        tpdo_event_timer_ms: status period [ms], 1..65535: the TPDO event timer, or the SYNC period.
        status_trigger: what sends the status TPDO: "event_timer" (transmission type 255 with the
            event timer 0x1800 sub 5) or "sync" (transmission type 1; the driver produces SYNC every
            ``tpdo_event_timer_ms``), for drives without an event timer.
        status_timeout_s: status older than this is a lost link (FAULT) [s]; must exceed the event timer.
            The default 0.25 s (12 event periods) is what a Python stack on a busy 2-core machine
            keeps without false alarms (gaps of 100–170 ms between status frames were seen here
            under load); lower it on a quiet, dedicated machine.
        heartbeat_ms: drive heartbeat producer time written to 0x1017 [ms]; 0 leaves the drive's value
            and disables heartbeat monitoring.
        heartbeat_timeout_s: no heartbeat for this long is a lost link [s]; must exceed the heartbeat period.
        connect_timeout_s: how long ``connect()`` waits for the node to answer and for status [s].
        sdo_timeout_s: SDO response timeout [s].
        velocity_unit: the drive's velocity unit: "counts_per_s" (CiA 402 position units per s) or
            "rpm" (motor rpm, as an EPOS2 uses); accelerations follow (per s).
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    host: str | None = None
    port: int | None = None
    node_id: int = 1
    encoder_counts_per_rev: int = 512
    quadrature: int = 4
    gear_ratio: float = 24.0
    lead_m_per_rev: float = 0.001
    max_position_m: float = 0.009
    max_speed_m_s: float = 0.005
    max_accel_m_s2: float = 0.05
    position_mode: str = "auto"
    zero: str = "current"
    homing_method: int = 37
    homing_timeout_s: float = 10.0
    tpdo_event_timer_ms: int = 20
    status_trigger: str = "event_timer"
    status_timeout_s: float = 0.25
    heartbeat_ms: int = 100
    heartbeat_timeout_s: float = 0.5
    connect_timeout_s: float = 3.0
    sdo_timeout_s: float = 0.3
    velocity_unit: str = "counts_per_s"

    def __post_init__(self) -> None:
        def bad(field: str, why: str) -> ValueError:
            return ValueError(f"CableConfig.{field} {why}, got {getattr(self, field)!r}")

        def positive(field: str) -> None:
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise bad(field, "must be a finite number > 0")

        if self.interface not in INTERFACES:
            raise bad("interface", f"must be one of {', '.join(INTERFACES)}")
        if not isinstance(self.channel, str) or not self.channel:
            raise bad("channel", "must be a non-empty string")
        if self.interface == "socketcand":
            if not self.host:
                raise bad("host", "is required for interface 'socketcand'")
            if self.port is None:
                raise bad("port", "is required for interface 'socketcand'")
        if self.port is not None and not (isinstance(self.port, int) and 1 <= self.port <= 65535):
            raise bad("port", "must be in 1..65535 or None")
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise bad("node_id", "must be an integer in 1..127")
        for field in ("bitrate", "encoder_counts_per_rev", "quadrature"):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise bad(field, "must be an integer > 0")
        for field in (
            "gear_ratio",
            "lead_m_per_rev",
            "max_position_m",
            "max_speed_m_s",
            "max_accel_m_s2",
            "homing_timeout_s",
            "status_timeout_s",
            "connect_timeout_s",
            "sdo_timeout_s",
        ):
            positive(field)
        if self.position_mode not in POSITION_MODES:
            raise bad("position_mode", f"must be one of {', '.join(POSITION_MODES)}")
        if self.status_trigger not in STATUS_TRIGGERS:
            raise bad("status_trigger", f"must be one of {', '.join(STATUS_TRIGGERS)}")
        if self.zero not in ZERO_METHODS:
            raise bad("zero", f"must be one of {', '.join(ZERO_METHODS)}")
        if self.velocity_unit not in VELOCITY_UNITS:
            raise bad("velocity_unit", f"must be one of {', '.join(VELOCITY_UNITS)}")
        if not (isinstance(self.homing_method, int) and -128 <= self.homing_method <= 127):
            raise bad("homing_method", "must be an integer in -128..127")
        if not (isinstance(self.tpdo_event_timer_ms, int) and 1 <= self.tpdo_event_timer_ms <= 65535):
            raise bad("tpdo_event_timer_ms", "must be an integer in 1..65535")
        if self.status_timeout_s <= self.tpdo_event_timer_ms / 1000.0:
            raise bad("status_timeout_s", f"must exceed the event timer ({self.tpdo_event_timer_ms} ms)")
        if not (isinstance(self.heartbeat_ms, int) and 0 <= self.heartbeat_ms <= 65535):
            raise bad("heartbeat_ms", "must be an integer in 0..65535")
        if self.heartbeat_ms and not self.heartbeat_timeout_s > self.heartbeat_ms / 1000.0:
            raise bad("heartbeat_timeout_s", f"must exceed the heartbeat period ({self.heartbeat_ms} ms)")
        if round(self.max_position_m * self.counts_per_m) > _INT32_MAX // 2:
            raise bad("max_position_m", "times counts_per_m overflows the drive's 32-bit position")

    @property
    def counts_per_m(self) -> float:
        """Drive position units per metre of cable: counts × quadrature × gear ÷ lead [1/m]."""
        return self.encoder_counts_per_rev * self.quadrature * self.gear_ratio / self.lead_m_per_rev

    def drive_velocity(self, speed_m_s: float) -> int:
        """A cable speed [m/s] (or acceleration [m/s²]) in the drive's unit (counts/s or motor rpm)."""
        counts_s = speed_m_s * self.counts_per_m
        if self.velocity_unit == "rpm":
            return max(1, round(counts_s * 60.0 / (self.encoder_counts_per_rev * self.quadrature)))
        return max(1, round(counts_s))

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus`` / ``canopen.Network.connect``."""
        kw: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "pcan":
            kw["bitrate"] = self.bitrate
        elif self.interface == "socketcand":
            kw["host"], kw["port"] = self.host, self.port
        elif self.interface == "udp_multicast" and self.port is not None:
            kw["port"] = self.port
        return kw


class CanopenCable:
    """The cable drive as a :class:`~workstation.hardware.base.CableDriver` (see the module docstring).

    Args:
        config: the drive settings.
    """

    def __init__(self, config: CableConfig) -> None:
        self.config = config
        self._cpm = config.counts_per_m
        self._max_counts = round(config.max_position_m * self._cpm)
        self._max_m = config.max_position_m
        self._lock = threading.Lock()  # guards the fields below; never held across I/O
        self._tx_lock = threading.Lock()  # serialises use of RPDO1 (sender thread vs reset)
        self._stop = threading.Event()
        # The mailbox from command()/hold() to the sender: one slot, written and read atomically.
        self._slot: int | object | None = None  # a target [counts], _HALT, or None (nothing)
        self._threads: list[threading.Thread] = []
        self._network: canopen.Network | None = None
        self._node: BaseNode402 | None = None
        self._rpdo: Any = None
        self._link = LinkState.DISCONNECTED  # never MOVING: that is READY + _streaming
        self._streaming = False
        self._fault = ""
        self._drive_fault = False
        self._code_read = False
        self._error_code = 0
        self._emcy_code = 0
        self._sw = 0
        self._pos_counts = 0
        self._stamp = 0.0
        self._hb_stamp = 0.0
        self._nmt_state: int | None = None
        self._nmt_grace_until = 0.0
        self._booted = False
        self._offset: int | None = None
        self._offset_c = 0  # the offset for the hot path [counts]
        self._mode = 0
        self.clamped_commands = 0  # finite targets clamped into [0, max]
        self.sent_targets = 0  # targets handed to the bus

    # ------------------------------------------------------------------------ the protocol
    def connect(self) -> None:
        """Bring the drive up (blocks; see the module docstring). Leaves the link READY or FAULT."""
        self.close()
        self._bring_up(initial=True)

    def state(self) -> CableState:
        """Latest measurement: position [m] from the last status TPDO and its arrival time."""
        now = time.monotonic()
        with self._lock:
            self._check_locked(now)
            offset = self._offset or 0
            link = LinkState.MOVING if self._link is LinkState.READY and self._streaming else self._link
            return CableState((self._pos_counts - offset) / self._cpm, self._stamp, link, self._fault_text_locked())

    def command(self, position_m: float) -> None:
        """Post the next target [m]: clamped into [0, max]; NaN/inf latches FAULT and halts. Never blocks.

        Only reads and writes attributes (no lock, no system call, no I/O): the target [counts]
        goes into a one-slot mailbox that the sender thread polls every millisecond while
        streaming (so a target leaves ≤ ~1 ms later; the latest one wins). Ignored unless the link
        is READY or MOVING.
        """
        if self._link is not LinkState.READY:
            return
        if not math.isfinite(position_m):
            with self._lock:
                if self._link is LinkState.READY:
                    self._link = LinkState.FAULT
                    self._fault = f"non-finite cable target refused ({position_m}); drive halted"
                    self._streaming = False
            self._slot = _HALT
            return
        if position_m < 0.0:
            self.clamped_commands += 1
            position_m = 0.0
        elif position_m > self._max_m:
            self.clamped_commands += 1
            position_m = self._max_m
        self._streaming = True
        self._slot = self._offset_c + round(position_m * self._cpm)

    def hold(self) -> None:
        """Stop commanding and halt the drive where it is (controlword bit 8, target = measured)."""
        self._streaming = False
        if self._node is not None:
            self._slot = _HALT

    def reset(self) -> None:
        """Clear a fault: fault reset on the drive, or reconnect after a lost link. Blocks.

        With a live link: controlword 0x00 then 0x80 (rising edge of bit 7), then back to
        OPERATION ENABLED (a few status periods, ≤ ~3 s). After a lost link (stale status or
        heartbeat, a reboot, a failed send): a full reconnect, ≤ ``connect_timeout_s`` plus a few
        SDO timeouts when the drive is still away. Call it where ``connect()`` is called, not
        on the loop's thread; not concurrently with ``connect()``/``close()``.
        """
        now = time.monotonic()
        with self._lock:
            self._check_locked(now)
            link = self._link
            if link is LinkState.READY or link is LinkState.CONNECTING:
                return
            lost = (
                self._node is None
                or now - self._stamp > self.config.status_timeout_s
                or self._heartbeat_lost_locked(now)
                or self._booted
                or self._nmt_state not in (None, c.NMT_OPERATIONAL)
                or self._fault.startswith("CAN send failed")
            )
            self._link = LinkState.CONNECTING
            self._streaming = False
        self._drain()
        if link is LinkState.DISCONNECTED or lost:
            self._teardown()
            self._bring_up(initial=link is LinkState.DISCONNECTED or self._offset is None)
            return
        try:
            self._recover_drive()
        except Exception as exc:  # any failure is a FAULT with its reason
            self._set_fault(f"reset failed: {exc}")

    def close(self) -> None:
        """Halt the drive (it stays enabled, holding position) and release the bus. Safe in any state."""
        if self._rpdo is not None:
            with self._lock:
                hold_at = self._pos_counts
            with contextlib.suppress(Exception):  # closing a lost link
                self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_HALT, hold_at)
        self._teardown()
        with self._lock:
            self._link = LinkState.DISCONNECTED
            self._fault = ""
            self._drive_fault = False

    # --------------------------------------------------------------------------- extras
    @property
    def mode(self) -> str:
        """The position mode in use: "csp", "pp" or "" before connect."""
        return {c.MODE_CYCLIC_SYNC_POSITION: "csp", c.MODE_PROFILE_POSITION: "pp"}.get(self._mode, "")

    @property
    def offset_counts(self) -> int | None:
        """Drive position [counts] that is 0 m (straight snake); None before zeroing."""
        return self._offset

    def to_counts(self, position_m: float) -> int:
        """The drive target for a cable position [m] (no clamping): offset + round(q × counts_per_m)."""
        return (self._offset or 0) + round(position_m * self._cpm)

    # ------------------------------------------------------------------------ bring-up
    def _bring_up(self, initial: bool) -> None:
        with self._lock:
            self._link = LinkState.CONNECTING
            self._fault = ""
            self._drive_fault = self._code_read = self._booted = False
            self._error_code = self._emcy_code = 0
            self._nmt_state = None
            self._nmt_grace_until = 0.0
            self._streaming = False
        self._drain()
        try:
            self._open(initial)
        except Exception as exc:  # connect never raises: FAULT with the reason
            reason = str(exc) if isinstance(exc, CableError) else f"{type(exc).__name__}: {exc}"
            log.warning("cable drive: connect failed: %s", reason)
            self._teardown()
            with self._lock:
                self._link = LinkState.FAULT
                self._fault = f"connect failed: {reason}"
            return
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._sender, name="cable-tx", daemon=True),
            threading.Thread(target=self._supervisor, name="cable-supervisor", daemon=True),
        ]
        for t in self._threads:
            t.start()
        with self._lock:
            self._link = LinkState.READY

    def _open(self, initial: bool) -> None:
        cfg = self.config
        network = canopen.Network()
        network.NOTIFIER_CYCLE = 0.1  # prompt shutdown of the notifier thread
        self._network = network
        try:
            network.connect(**cfg.bus_kwargs())
        except Exception as exc:
            raise CableError(f"cannot open {cfg.interface} {cfg.channel}: {exc}") from exc
        node = BaseNode402(cfg.node_id, str(c.eds_path()))
        node.TIMEOUT_SWITCH_STATE_FINAL = 2.0
        node.TIMEOUT_SWITCH_STATE_SINGLE = 1.0
        node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        network.add_node(node)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        self._node = node

        deadline = time.monotonic() + cfg.connect_timeout_s
        while True:
            try:
                device_type = int(node.sdo[c.DEVICE_TYPE].raw)
                break
            except canopen.SdoCommunicationError as exc:
                if time.monotonic() > deadline:
                    raise CableError(
                        f"no answer from node {cfg.node_id} on {cfg.interface} {cfg.channel} "
                        f"within {cfg.connect_timeout_s:g} s"
                    ) from exc
        if device_type & 0xFFFF != c.PROFILE_CIA402:
            raise CableError(f"node {cfg.node_id} is not a CiA 402 drive (device type 0x{device_type:08X})")
        if cfg.heartbeat_ms:
            node.sdo[c.PRODUCER_HEARTBEAT_MS].raw = cfg.heartbeat_ms
            try:
                node.nmt.wait_for_heartbeat(max(0.1, deadline - time.monotonic()))
            except NmtError as exc:
                raise CableError(f"no heartbeat from node {cfg.node_id}") from exc
        with self._lock:
            was_operational = self._nmt_state == c.NMT_OPERATIONAL and not self._booted
            self._booted = False
        node.nmt.state = "PRE-OPERATIONAL"

        supported = int(node.sdo[c.SUPPORTED_DRIVE_MODES].raw)
        self._mode = _choose_mode(cfg.position_mode, supported)
        if cfg.zero == "homing" and not supported & c.MODE_SUPPORT_BIT[c.MODE_HOMING]:
            raise CableError(f"zero 'homing' but the drive offers no homing mode (0x6502 = 0x{supported:X})")
        self._configure_pdos(node)
        node.sdo[c.MAX_PROFILE_VELOCITY].raw = cfg.drive_velocity(cfg.max_speed_m_s)
        node.sdo[c.PROFILE_VELOCITY].raw = cfg.drive_velocity(cfg.max_speed_m_s)
        node.sdo[c.PROFILE_ACCELERATION].raw = cfg.drive_velocity(cfg.max_accel_m_s2)
        node.sdo[c.PROFILE_DECELERATION].raw = cfg.drive_velocity(cfg.max_accel_m_s2)
        with self._lock:
            self._stamp = 0.0
        node.nmt.state = "OPERATIONAL"
        if cfg.status_trigger == "sync":
            network.sync.start(cfg.tpdo_event_timer_ms / 1000.0)
        with self._lock:
            # A heartbeat already on its way may still say PRE-OPERATIONAL: trust them again later.
            self._nmt_state = c.NMT_OPERATIONAL
            self._nmt_grace_until = time.monotonic() + 0.05 + cfg.heartbeat_ms / 1000.0
        self._wait(lambda: self._stamp > 0.0, cfg.connect_timeout_s, "no status TPDO from the drive")

        if self._statusword() & c.SW_FAULT:
            self._fault_reset()

        if not initial and was_operational and self._offset is not None:
            pass  # the drive kept running: its counter, and the zero, are still valid
        elif cfg.zero == "homing":
            self._home()
            self._offset = 0
        elif not initial:
            raise CableError(
                "the drive restarted, so the zero taken at enable is lost: straighten the snake and connect() again"
            )
        self._set_mode(self._mode)
        self._enable()
        if cfg.zero == "current" and (initial or self._offset is None):
            with self._lock:
                self._offset = self._pos_counts
        assert self._offset is not None
        self._offset_c = self._offset
        self._write_limits()

    def _configure_pdos(self, node: BaseNode402) -> None:
        node.tpdo.read()
        node.rpdo.read()
        for maps in (node.tpdo, node.rpdo):
            for n, pdo_map in maps.map.items():  # type: ignore[union-attr]
                if n != 1 and pdo_map.enabled:
                    pdo_map.enabled = False
                    pdo_map.save()
        tpdo = node.tpdo[1]
        tpdo.clear()
        tpdo.add_variable(c.STATUSWORD)
        tpdo.add_variable(c.POSITION_ACTUAL)
        tpdo.add_variable(c.MODES_OF_OPERATION_DISPLAY)
        if self.config.status_trigger == "sync":
            tpdo.trans_type, tpdo.event_timer = 1, None  # on every SYNC; sub 5 left alone
        else:
            tpdo.trans_type, tpdo.event_timer = 255, self.config.tpdo_event_timer_ms
        tpdo.enabled = True
        tpdo.save()
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(c.CONTROLWORD)
        rpdo.add_variable(c.TARGET_POSITION)
        rpdo.trans_type = 255
        rpdo.enabled = True
        rpdo.save()
        node.setup_pdos(upload=False)  # BaseNode402's TPDO cache and RPDO pointers
        # Buses that echo our own frames (udp_multicast does) would feed RPDO1 back to its map;
        # two echoes make python-canopen think it is sent periodically, and BaseNode402 then
        # stops transmitting controlwords. We only send RPDOs: do not listen to them.
        network = node.network
        for rx_map in node.rpdo.map.values():  # type: ignore[union-attr]
            if rx_map.cob_id is not None and rx_map.on_message in network.subscribers.get(rx_map.cob_id, []):
                network.unsubscribe(rx_map.cob_id, rx_map.on_message)
        tpdo.add_callback(self._on_status)
        self._rpdo = rpdo

    def _write_limits(self) -> None:
        assert self._node is not None and self._offset is not None
        try:
            self._node.sdo[c.SOFTWARE_POSITION_LIMIT][1].raw = self._offset
            self._node.sdo[c.SOFTWARE_POSITION_LIMIT][2].raw = self._offset + self._max_counts
        except (canopen.SdoAbortedError, KeyError) as exc:
            log.warning("cable drive: software position limits not set (%s); the driver still clamps", exc)

    def _set_mode(self, mode: int) -> None:
        assert self._node is not None
        self._node.sdo[c.MODES_OF_OPERATION].raw = mode
        self._wait(lambda: self._mode_display() == mode, 1.0, f"the drive did not switch to mode {mode}")

    def _enable(self) -> None:
        """CiA 402 state machine to OPERATION ENABLED, the RPDO's target copy = measured position."""
        assert self._node is not None
        with self._tx_lock:
            self._rpdo_copy(self._measured())
            try:
                self._node.state = "OPERATION ENABLED"
            except RuntimeError as exc:
                raise CableError(f"cannot reach OPERATION ENABLED (drive is {self._node.state}): {exc}") from exc
        self._drain()
        with self._lock:
            self._streaming = False

    def _fault_reset(self) -> None:
        """Rising edge of controlword bit 7 (0x00 then 0x80), then wait until the fault bit clears."""
        hold_at = self._measured()
        self._send(c.CMD_DISABLE_VOLTAGE, hold_at)
        self._send(c.CMD_FAULT_RESET, hold_at)
        self._wait(lambda: not self._statusword() & c.SW_FAULT, 1.0, "the drive stayed in FAULT after a fault reset")
        self._send(c.CMD_DISABLE_VOLTAGE, hold_at)
        with self._lock:
            self._drive_fault = self._code_read = False
            self._error_code = self._emcy_code = 0

    def _home(self) -> None:
        assert self._node is not None
        cfg = self.config
        self._node.sdo[c.HOMING_METHOD].raw = cfg.homing_method
        self._set_mode(c.MODE_HOMING)
        self._enable()
        hold_at = self._measured()
        self._send(c.CMD_ENABLE_OPERATION, hold_at)
        self._send(c.CMD_ENABLE_OPERATION | c.CW_NEW_SETPOINT, hold_at)
        done = c.SW_SETPOINT_ACK | c.SW_TARGET_REACHED

        def finished() -> bool:
            sw = self._statusword()
            if sw & c.SW_FOLLOWING_ERROR or sw & c.SW_FAULT:
                raise CableError(f"homing (method {cfg.homing_method}) failed: statusword 0x{sw:04X}")
            return sw & done == done

        self._wait(finished, cfg.homing_timeout_s, f"homing (method {cfg.homing_method}) did not finish")
        self._send(c.CMD_ENABLE_OPERATION, self._measured())

    def _recover_drive(self) -> None:
        """Reset path for a live link: fault reset if faulted, then enable again (keeps the zero)."""
        if self._statusword() & c.SW_FAULT:
            self._fault_reset()
        if self._mode_display() != self._mode:
            self._set_mode(self._mode)
        self._enable()
        with self._lock:
            self._fault = ""
            self._drive_fault = self._code_read = False
            self._error_code = self._emcy_code = 0
            self._link = LinkState.READY

    # --------------------------------------------------------------------------- helpers
    def _wait(self, cond: Any, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise CableError(f"{what} within {timeout_s:g} s")
            time.sleep(0.002)

    def _statusword(self) -> int:
        with self._lock:
            return self._sw

    def _measured(self) -> int:
        with self._lock:
            return self._pos_counts

    def _mode_display(self) -> int:
        assert self._node is not None
        return int(self._node.tpdo_values.get(c.MODES_OF_OPERATION_DISPLAY, -999))

    def _rpdo_copy(self, target: int) -> None:
        self._rpdo[c.TARGET_POSITION].raw = target

    def _send(self, cw: int, target: int) -> None:
        """One RPDO1 frame (controlword, target); the PDO's copy keeps both."""
        with self._tx_lock:
            self._rpdo[c.CONTROLWORD].raw = cw
            self._rpdo[c.TARGET_POSITION].raw = target
            self._rpdo.transmit()

    def _set_fault(self, reason: str) -> None:
        with self._lock:
            self._link = LinkState.FAULT
            self._fault = reason

    def _heartbeat_lost_locked(self, now: float) -> bool:
        return bool(self.config.heartbeat_ms) and now - self._hb_stamp > self.config.heartbeat_timeout_s

    def _check_locked(self, now: float) -> None:
        """Latch FAULT when the link is up but the status is stale, the heartbeat lost or the drive faulted."""
        if self._link is not LinkState.READY:
            return
        cfg = self.config
        reason = ""
        age = now - self._stamp
        if age > cfg.status_timeout_s:
            reason = (
                f"cable drive silent: no status for {age * 1e3:.0f} ms (timeout {cfg.status_timeout_s * 1e3:.0f} ms)"
            )
        elif self._heartbeat_lost_locked(now):
            hb_age = now - self._hb_stamp
            reason = f"no heartbeat from node {cfg.node_id} for {hb_age * 1e3:.0f} ms"
        elif self._booted:
            reason = "the drive restarted (boot-up message)"
        elif self._nmt_state is not None and self._nmt_state != c.NMT_OPERATIONAL:
            reason = f"the drive left NMT OPERATIONAL (state {self._nmt_state})"
        elif self._sw & c.SW_FAULT:
            self._drive_fault = True
            reason = "drive fault"
        elif c.state_name(self._sw) != "OPERATION ENABLED":
            reason = f"the drive left OPERATION ENABLED ({c.state_name(self._sw)})"
        if reason:
            self._link = LinkState.FAULT
            self._fault = reason
            self._streaming = False

    def _fault_text_locked(self) -> str:
        if self._drive_fault and self._link is LinkState.FAULT:
            code = self._error_code or self._emcy_code
            return f"drive fault {c.error_text(code)}" if code else "drive fault (error code not read yet)"
        return self._fault

    # ------------------------------------------------------------- callbacks and threads
    def _on_status(self, pdo_map: Any) -> None:
        """Status TPDO (notifier thread): statusword, position actual, mode display."""
        mapped = pdo_map.map
        sw, pos = int(mapped[0].raw), int(mapped[1].raw)
        now = time.monotonic()
        with self._lock:
            self._sw, self._pos_counts, self._stamp = sw, pos, now

    def _on_heartbeat(self, state: int) -> None:
        now = time.monotonic()
        with self._lock:
            self._hb_stamp = now
            if state == c.NMT_BOOT_UP:
                self._booted = True
            if now >= self._nmt_grace_until:
                self._nmt_state = state

    def _on_emcy(self, err: Any) -> None:
        if err.code:
            with self._lock:
                self._emcy_code = int(err.code)

    def _drain(self) -> None:
        """Empty the mailbox (before enabling: nothing old may go out afterwards)."""
        self._slot = None

    def _sender(self) -> None:
        """Polls the mailbox and sends a new target (or a halt); the only RPDO user while the link is up.

        Polling (every 1 ms while active, every 10 ms after 0.2 s without a new item) keeps
        ``command()`` free of the system call a wake-up would cost on the loop's thread.
        """
        pp = self._mode == c.MODE_PROFILE_POSITION
        last: int | object | None = None
        last_change = 0.0
        tick = 0.01
        while not self._stop.wait(tick):
            item = self._slot
            now = time.monotonic()
            if item is None or item == last:
                last = item
                tick = 0.001 if now - last_change < 0.2 else 0.01
                continue
            last, last_change, tick = item, now, 0.001
            with self._lock:
                self._check_locked(now)
                live = self._link is LinkState.READY
                hold_at = self._pos_counts
            try:
                if item is _HALT:
                    self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_HALT, hold_at)
                elif live and isinstance(item, int):
                    if pp:
                        self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY, item)
                        self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_NEW_SETPOINT, item)
                    else:
                        self._send(c.CMD_ENABLE_OPERATION, item)
                    self.sent_targets += 1
            except Exception as exc:  # a failed send is a FAULT, never an exception
                with self._lock:
                    if self._link is LinkState.READY:
                        self._link = LinkState.FAULT
                        self._fault = f"CAN send failed: {type(exc).__name__}: {exc}"
                        self._streaming = False

    def _supervisor(self) -> None:
        """Latches link faults every 10 ms; reads 0x603F once after a drive fault."""
        while not self._stop.wait(0.01):
            with self._lock:
                self._check_locked(time.monotonic())
                need_code = self._drive_fault and not self._code_read and self._link is LinkState.FAULT
            if need_code and self._node is not None:
                try:
                    code = int(self._node.sdo[c.ERROR_CODE].raw)
                except Exception:  # the EMCY code (if any) stays in the text
                    code = 0
                with self._lock:
                    self._code_read = True
                    if code:
                        self._error_code = code

    def _teardown(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        network, self._network, self._node, self._rpdo = self._network, None, None, None
        if network is not None:
            try:
                network.sync.stop()
                network.disconnect()
            except Exception as exc:  # releasing a broken bus
                log.warning("cable drive: disconnect: %s", exc)


def _choose_mode(requested: str, supported: int) -> int:
    """The position mode to use, from ``position_mode`` and the drive's 0x6502."""
    csp = bool(supported & c.MODE_SUPPORT_BIT[c.MODE_CYCLIC_SYNC_POSITION])
    pp = bool(supported & c.MODE_SUPPORT_BIT[c.MODE_PROFILE_POSITION])
    if requested == "csp" and not csp:
        raise CableError(
            f"position_mode 'csp' but the drive offers no cyclic synchronous position (0x6502 = 0x{supported:X})"
        )
    if requested == "pp" and not pp:
        raise CableError(f"position_mode 'pp' but the drive offers no profile position (0x6502 = 0x{supported:X})")
    if requested == "csp" or (requested == "auto" and csp):
        return c.MODE_CYCLIC_SYNC_POSITION
    if pp:
        return c.MODE_PROFILE_POSITION
    raise CableError(f"the drive offers no position mode this driver uses (0x6502 = 0x{supported:X})")
