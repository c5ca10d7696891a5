"""Bringing the CiA 402 cable drive up: the steps of ``CanopenCable.connect()``, in that order.

Open the bus; find the node (an SDO read of the device type, which must be CiA 402); set the
heartbeat producer (0x1017) and wait for a heartbeat; make the drive watch the workstation's
own heartbeat (:func:`supervise_master`: consumer heartbeat 0x1016, abort connection option
0x6007 = quick stop); NMT PRE-OPERATIONAL; choose the position
mode from the supported drive modes 0x6502 (:func:`choose_mode`); map the PDOs
(:func:`configure_pdos`); write the profile limits; NMT OPERATIONAL; clear a pending fault
(:func:`fault_reset`); zero (or :func:`home`); enable (CiA 402 state machine to OPERATION
ENABLED); write the software position limits 0x607D = offset + [0, max] counts.

Controlword and target share RPDO1, so the driver sets the PDO's target copy to the measured
position before any state change: a controlword never re-sends a stale target. The steps that
walk the state machine reach the driver's status and RPDO1 through :class:`DriveIO`.
Sequence, PDO mapping and modes in detail: docs/cable-drive.md.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import canopen
from canopen.nmt import NmtError
from canopen.profiles.p402 import BaseNode402

from workstation.hardware import cia402 as c
from workstation.hardware.cable_config import CableConfig

log = logging.getLogger(__name__)


class CableError(Exception):
    """The cable drive could not be brought up (the reason becomes the FAULT text)."""


@dataclass(frozen=True, slots=True)
class DriveIO:
    """The driver's side of the state-machine steps.

    Attributes:
        statusword: the latest statusword (from the status TPDO).
        measured: the latest position actual [counts].
        send: one RPDO1 frame ``(controlword, target [counts])``.
        enable: to OPERATION ENABLED with the RPDO's target copy = the measured position.
    """

    statusword: Callable[[], int]
    measured: Callable[[], int]
    send: Callable[[int, int], None]
    enable: Callable[[], None]


def wait_for(cond: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``cond`` every 2 ms; CableError ``"{what} within {timeout_s} s"`` when it stays false."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise CableError(f"{what} within {timeout_s:g} s")
        time.sleep(0.002)


def connect_bus(network: canopen.Network, cfg: CableConfig) -> None:
    """Open the CAN bus of ``cfg`` on ``network`` (its notifier thread stops promptly on disconnect)."""
    network.NOTIFIER_CYCLE = 0.1
    try:
        network.connect(**cfg.bus_kwargs())
    except Exception as exc:
        raise CableError(f"cannot open {cfg.interface} {cfg.channel}: {exc}") from exc


def add_drive(
    network: canopen.Network, cfg: CableConfig, on_heartbeat: Callable[[int], None], on_emcy: Callable[[Any], None]
) -> BaseNode402:
    """The drive's node on ``network`` (the shipped EDS), with the heartbeat and EMCY callbacks."""
    node = BaseNode402(cfg.node_id, str(c.eds_path()))
    node.TIMEOUT_SWITCH_STATE_FINAL = 2.0
    node.TIMEOUT_SWITCH_STATE_SINGLE = 1.0
    node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
    network.add_node(node)
    node.nmt.add_heartbeat_callback(on_heartbeat)
    node.emcy.add_callback(on_emcy)
    return node


def find_drive(node: BaseNode402, cfg: CableConfig, deadline: float) -> None:
    """Read the device type (0x1000) until the node answers (by ``deadline``); it must be CiA 402."""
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


def start_heartbeat(node: BaseNode402, cfg: CableConfig, deadline: float) -> None:
    """Write ``heartbeat_ms`` to 0x1017 and wait (until ``deadline``, ≥ 0.1 s) for a heartbeat; 0: skip."""
    if not cfg.heartbeat_ms:
        return
    node.sdo[c.PRODUCER_HEARTBEAT_MS].raw = cfg.heartbeat_ms
    try:
        node.nmt.wait_for_heartbeat(max(0.1, deadline - time.monotonic()))
    except NmtError as exc:
        raise CableError(f"no heartbeat from node {cfg.node_id}") from exc


def supervise_master(node: BaseNode402, cfg: CableConfig) -> None:
    """Make the drive quick-stop when the workstation's heartbeat stops (it must already be produced).

    Writes the abort connection option 0x6007 = 3 (quick stop) first, then the consumer heartbeat
    0x1016 sub 1 = (``master_node_id`` << 16) | ``drive_heartbeat_timeout_ms``, and reads both
    back: a drive that does not keep them cannot watch the workstation, so bring-up fails.
    """
    entry = c.consumer_heartbeat(cfg.master_node_id, cfg.drive_heartbeat_timeout_ms)
    try:
        node.sdo[c.ABORT_CONNECTION_OPTION].raw = c.ABORT_QUICK_STOP
        node.sdo[c.CONSUMER_HEARTBEAT][1].raw = entry
        option = int(node.sdo[c.ABORT_CONNECTION_OPTION].raw)
        got = int(node.sdo[c.CONSUMER_HEARTBEAT][1].raw)
    except (canopen.SdoAbortedError, KeyError) as exc:
        raise CableError(f"the drive refused the heartbeat supervision (0x1016 / 0x6007): {exc}") from exc
    if option != c.ABORT_QUICK_STOP or got != entry:
        raise CableError(
            f"the drive did not keep the heartbeat supervision (0x6007 = {option}, 0x1016 sub 1 = 0x{got:08X}; "
            f"wrote {c.ABORT_QUICK_STOP} and 0x{entry:08X})"
        )


def release_master(node: BaseNode402) -> None:
    """Switch the drive's consumer heartbeat off (0x1016 sub 1 = 0): a deliberate close is no loss."""
    node.sdo[c.CONSUMER_HEARTBEAT][1].raw = 0


def position_mode(node: BaseNode402, cfg: CableConfig) -> int:
    """The mode of operation to use, from the drive's 0x6502; it must also offer homing if ``zero="homing"``."""
    supported = int(node.sdo[c.SUPPORTED_DRIVE_MODES].raw)
    mode = choose_mode(cfg.position_mode, supported)
    if cfg.zero == "homing" and not supported & c.MODE_SUPPORT_BIT[c.MODE_HOMING]:
        raise CableError(f"zero 'homing' but the drive offers no homing mode (0x6502 = 0x{supported:X})")
    return mode


def choose_mode(requested: str, supported: int) -> int:
    """The position mode to use, from ``position_mode`` and the drive's 0x6502.

    "auto" takes cyclic synchronous position when offered, otherwise profile position.
    """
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


def configure_pdos(node: BaseNode402, cfg: CableConfig, on_status: Callable[[Any], None]) -> Any:
    """Map the PDOs over SDO (all but PDO 1 disabled) and return RPDO1.

    TPDO1: statusword, position actual, mode display; transmission type 255 with the event timer
    ``tpdo_event_timer_ms``, or type 1 (on every SYNC) with ``status_trigger="sync"``; each one
    goes to ``on_status``. RPDO1: controlword, target position; type 255.
    """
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
    if cfg.status_trigger == "sync":
        tpdo.trans_type, tpdo.event_timer = 1, None  # on every SYNC; sub 5 left alone
    else:
        tpdo.trans_type, tpdo.event_timer = 255, cfg.tpdo_event_timer_ms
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
    tpdo.add_callback(on_status)
    return rpdo


def write_profile(node: BaseNode402, cfg: CableConfig) -> None:
    """Max profile velocity, profile velocity, acceleration and deceleration, in the drive's unit."""
    node.sdo[c.MAX_PROFILE_VELOCITY].raw = cfg.drive_velocity(cfg.max_speed_m_s)
    node.sdo[c.PROFILE_VELOCITY].raw = cfg.drive_velocity(cfg.max_speed_m_s)
    node.sdo[c.PROFILE_ACCELERATION].raw = cfg.drive_velocity(cfg.max_accel_m_s2)
    node.sdo[c.PROFILE_DECELERATION].raw = cfg.drive_velocity(cfg.max_accel_m_s2)


def write_position_limits(node: BaseNode402, lo_counts: int, hi_counts: int) -> None:
    """Software position limits 0x607D (a range check in the drive); a drive without them only warns."""
    try:
        node.sdo[c.SOFTWARE_POSITION_LIMIT][1].raw = lo_counts
        node.sdo[c.SOFTWARE_POSITION_LIMIT][2].raw = hi_counts
    except (canopen.SdoAbortedError, KeyError) as exc:
        log.warning("cable drive: software position limits not set (%s); the driver still clamps", exc)


def mode_display(node: BaseNode402) -> int:
    """The mode of operation display (0x6061) from the last status TPDO (-999 before one)."""
    return int(node.tpdo_values.get(c.MODES_OF_OPERATION_DISPLAY, -999))


def set_mode(node: BaseNode402, mode: int) -> None:
    """Write the mode of operation (0x6060) and wait until the drive displays it."""
    node.sdo[c.MODES_OF_OPERATION].raw = mode
    wait_for(lambda: mode_display(node) == mode, 1.0, f"the drive did not switch to mode {mode}")


def enable_operation(node: BaseNode402) -> None:
    """Walk the CiA 402 state machine to OPERATION ENABLED (python-canopen sends the controlwords)."""
    try:
        node.state = "OPERATION ENABLED"
    except RuntimeError as exc:
        raise CableError(f"cannot reach OPERATION ENABLED (drive is {node.state}): {exc}") from exc


def fault_reset(io: DriveIO) -> None:
    """Rising edge of controlword bit 7 (0x00 then 0x80), then wait until the fault bit clears."""
    hold_at = io.measured()
    io.send(c.CMD_DISABLE_VOLTAGE, hold_at)
    io.send(c.CMD_FAULT_RESET, hold_at)
    wait_for(lambda: not io.statusword() & c.SW_FAULT, 1.0, "the drive stayed in FAULT after a fault reset")
    io.send(c.CMD_DISABLE_VOLTAGE, hold_at)


def home(node: BaseNode402, cfg: CableConfig, io: DriveIO) -> None:
    """CiA 402 homing with ``homing_method``: start (bit 4), wait for attained + target reached."""
    node.sdo[c.HOMING_METHOD].raw = cfg.homing_method
    set_mode(node, c.MODE_HOMING)
    io.enable()
    hold_at = io.measured()
    io.send(c.CMD_ENABLE_OPERATION, hold_at)
    io.send(c.CMD_ENABLE_OPERATION | c.CW_NEW_SETPOINT, hold_at)
    done = c.SW_SETPOINT_ACK | c.SW_TARGET_REACHED

    def finished() -> bool:
        sw = io.statusword()
        if sw & c.SW_FOLLOWING_ERROR or sw & c.SW_FAULT:
            raise CableError(f"homing (method {cfg.homing_method}) failed: statusword 0x{sw:04X}")
        return sw & done == done

    wait_for(finished, cfg.homing_timeout_s, f"homing (method {cfg.homing_method}) did not finish")
    io.send(c.CMD_ENABLE_OPERATION, io.measured())
