"""Settings of the CANopen cable drive (:class:`CableConfig`) and the scaling from metres to counts.

The drive counts encoder edges at the motor; the cable moves ``lead_m_per_rev`` per gearbox
output revolution, so

    counts_per_m = encoder_counts_per_rev × quadrature × gear_ratio ÷ lead_m_per_rev
    target_counts = offset_counts + round(q_m × counts_per_m),   q_m ∈ [0, max_position_m]

with ``offset_counts`` the drive position that means "straight snake" (the zero, see
docs/cable-drive.md). The four factors scale every limit the driver and the drive enforce, so
they have no defaults; every limit and timeout has a physical upper bound (``LIMITS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from workstation.kinematics import Q_SDM_MAX_M

INTERFACES = ("socketcan", "pcan", "socketcand", "udp_multicast", "virtual")
ZERO_METHODS = ("current", "homing")
STATUS_TRIGGERS = ("event_timer", "sync")
POSITION_MODES = ("auto", "csp", "pp")
VELOCITY_UNITS = ("counts_per_s", "rpm")
_INT32_MAX = 2**31 - 1

LIMITS: dict[str, tuple[float, str]] = {
    "max_position_m": (Q_SDM_MAX_M, "the snake's cable range"),
    "max_speed_m_s": (0.05, "the controller's largest cable speed limit"),
    "max_accel_m_s2": (1.0, "0.05 m/s reached within 50 ms"),
    "status_timeout_s": (1.0, "a lost link must show within a second"),
    "heartbeat_timeout_s": (1.0, "a lost link must show within a second"),
    "connect_timeout_s": (60.0, "a bring-up that blocks longer is a hang"),
    "sdo_timeout_s": (5.0, "a drive that answers later is gone"),
    "homing_timeout_s": (300.0, "homing over the whole screw at a slow speed"),
}
"""Upper bounds of the limits and timeouts (value, why): a larger value switches a check off."""

MASTER_HEARTBEAT_MS = (10, 250)
"""Range of the workstation's heartbeat period [ms]: the drive's consumer time is at most 3 periods."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CableConfig:
    """Settings of the CANopen cable drive. Checked on construction (ValueError naming the field).

    The four scaling factors (``encoder_counts_per_rev``, ``quadrature``, ``gear_ratio``,
    ``lead_m_per_rev``) are required: they scale the clamp, the drive's software limits and its
    profile, and a wrong default would be a wrong limit. Limits and timeouts are bounded by ``LIMITS``.

    Attributes:
        encoder_counts_per_rev: encoder lines per motor revolution (512 on the lab's EPOS2 motors).
        quadrature: edges counted per line (4 for a quadrature count; 1 if the encoder gives counts).
        gear_ratio: motor revolutions per gearbox output revolution (24 on the lab's EPOS2 motors).
        lead_m_per_rev: cable travel per gearbox output revolution [m]: the screw lead, or π × the
            diameter of the capstan/pulley; measure it.
        interface: python-can interface: "socketcan", "pcan", "socketcand", "udp_multicast", "virtual".
        channel: interface channel ("can0", "PCAN_USBBUS1", a multicast group, a virtual bus name).
        bitrate: CAN bitrate [bit/s] (passed to interfaces that set it, e.g. pcan; socketcan's is set by ``ip link``).
        host: socketcand server host (required for "socketcand").
        port: socketcand TCP port (required for "socketcand") or the udp_multicast UDP port (optional).
        node_id: CANopen node id of the drive, 1..127.
        max_position_m: cable range upper bound [m] (range is 0..max; 0 = straight snake), at most
            the snake's range (``Q_SDM_MAX_M``).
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
            The default (12 event periods) is loose so that a Python stack on a busy machine raises
            no false alarms (docs/cable-drive.md); lower it on a quiet, dedicated machine.
        heartbeat_ms: drive heartbeat producer time written to 0x1017 [ms]; 0 leaves the drive's value
            and disables heartbeat monitoring.
        heartbeat_timeout_s: no heartbeat for this long is a lost link [s]; must exceed the heartbeat period.
        connect_timeout_s: how long ``connect()`` waits for the node to answer and for status [s].
        sdo_timeout_s: SDO response timeout [s].
        velocity_unit: the drive's velocity unit: "counts_per_s" (CiA 402 position units per s) or
            "rpm" (motor rpm, as an EPOS2 uses); accelerations follow (per s).
        master_node_id: the workstation's node id, 1..127, ≠ ``node_id``: its heartbeat goes out
            on COB-ID 0x700 + id, and the drive's consumer heartbeat (0x1016) watches that id.
        master_heartbeat_ms: the workstation's heartbeat period [ms], in 10..250.
        drive_heartbeat_timeout_ms: the drive's consumer heartbeat time (0x1016) [ms], above one
            and at most 3 heartbeat periods: without a heartbeat for that long the drive quick-stops
            (abort connection option 0x6007 = 3), so a dead or frozen workstation stops it.
    """

    encoder_counts_per_rev: int = field(metadata={"help": "encoder lines per motor revolution"})
    quadrature: int = field(metadata={"help": "edges counted per encoder line (4 for a quadrature count)"})
    gear_ratio: float = field(metadata={"help": "motor revolutions per gearbox output revolution"})
    lead_m_per_rev: float = field(
        metadata={"help": "cable travel per gearbox output revolution [m]: the screw lead, or π × pulley diameter"}
    )
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    host: str | None = None
    port: int | None = None
    node_id: int = 1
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
    master_node_id: int = 127
    master_heartbeat_ms: int = 100
    drive_heartbeat_timeout_ms: int = 250

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"CableConfig.{name} {why}, got {getattr(self, name)!r}")

        def positive(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise bad(name, "must be a finite number > 0")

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
        for name in ("bitrate", "encoder_counts_per_rev", "quadrature"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise bad(name, "must be an integer > 0")
        for name in ("gear_ratio", "lead_m_per_rev", *LIMITS):
            positive(name)
        for name, (upper, why) in LIMITS.items():
            if getattr(self, name) > upper:
                raise bad(name, f"must be ≤ {upper:g} ({why})")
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
        if not (isinstance(self.master_node_id, int) and 1 <= self.master_node_id <= 127):
            raise bad("master_node_id", "must be an integer in 1..127")
        if self.master_node_id == self.node_id:
            raise bad("master_node_id", "must differ from the drive's node_id")
        lo, hi = MASTER_HEARTBEAT_MS
        if not (isinstance(self.master_heartbeat_ms, int) and lo <= self.master_heartbeat_ms <= hi):
            raise bad("master_heartbeat_ms", f"must be an integer in {lo}..{hi} [ms]")
        hb, consumer = self.master_heartbeat_ms, self.drive_heartbeat_timeout_ms
        if not (isinstance(consumer, int) and hb < consumer <= 3 * hb):
            raise bad(
                "drive_heartbeat_timeout_ms",
                f"must be an integer above one and at most 3 heartbeat periods ({hb}..{3 * hb} ms]",
            )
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
