"""CiA 402 (CANopen drives and motion control) constants shared by the cable driver and its peer.

Object indices, controlword commands, statusword bits and modes of operation, as in CiA 402 part 2,
plus the small object dictionary both sides load (``cia402_cable.eds``, package data).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

# Object dictionary indices used by the driver and the peer.
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016  # sub 1: (producer node id << 16) | consumer time [ms]; 0 = off
PRODUCER_HEARTBEAT_MS = 0x1017
DEVICE_TYPE = 0x1000
ABORT_CONNECTION_OPTION = 0x6007  # the drive's reaction to a heartbeat (or other connection) loss
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
HOME_OFFSET = 0x607C
SOFTWARE_POSITION_LIMIT = 0x607D  # sub 1 min, sub 2 max [position units]
MAX_PROFILE_VELOCITY = 0x607F
PROFILE_VELOCITY = 0x6081
PROFILE_ACCELERATION = 0x6083
PROFILE_DECELERATION = 0x6084
HOMING_METHOD = 0x6098
SUPPORTED_DRIVE_MODES = 0x6502

PROFILE_CIA402 = 0x0192  # low 16 bits of the device type (0x1000) of a CiA 402 device

# Controlword (0x6040) bits and commands.
CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004  # active low
CW_ENABLE_OPERATION = 0x0008
CW_NEW_SETPOINT = 0x0010  # profile position: rising edge latches 0x607A; homing: start
CW_CHANGE_IMMEDIATELY = 0x0020  # profile position: a new set-point replaces the running one
CW_RELATIVE = 0x0040  # profile position: target relative to the current one
CW_FAULT_RESET = 0x0080  # rising edge clears a fault
CW_HALT = 0x0100

CMD_DISABLE_VOLTAGE = 0x0000
CMD_QUICK_STOP = 0x0002
CMD_SHUTDOWN = 0x0006
CMD_SWITCH_ON = 0x0007
CMD_ENABLE_OPERATION = 0x000F
CMD_FAULT_RESET = 0x0080

# Device control commands: (controlword mask, value) on bits 0..3; exactly one matches any
# controlword ("SWITCH ON" also means "disable operation"). A fault reset is the rising edge of
# bit 7 (CW_FAULT_RESET), checked before these.
COMMAND_MASKS: dict[str, tuple[int, int]] = {
    "DISABLE VOLTAGE": (0x02, 0x00),
    "QUICK STOP": (0x06, 0x02),
    "SHUTDOWN": (0x07, 0x06),
    "SWITCH ON": (0x0F, 0x07),
    "ENABLE OPERATION": (0x0F, 0x0F),
}

# Statusword (0x6041) bits.
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # active low: 1 = no quick stop
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_SETPOINT_ACK = 0x1000  # profile position: set-point acknowledged; homing: homing attained
SW_FOLLOWING_ERROR = 0x2000  # homing: homing error

# Drive states: (statusword mask, value), as CiA 402 table 30.
STATE_MASKS: dict[str, tuple[int, int]] = {
    "NOT READY TO SWITCH ON": (0x4F, 0x00),
    "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21),
    "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27),
    "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT REACTION ACTIVE": (0x4F, 0x0F),
    "FAULT": (0x4F, 0x08),
}

# Modes of operation (0x6060 / 0x6061) and their bit in the supported drive modes (0x6502).
MODE_PROFILE_POSITION = 1
MODE_HOMING = 6
MODE_INTERPOLATED_POSITION = 7
MODE_CYCLIC_SYNC_POSITION = 8
MODE_SUPPORT_BIT = {
    MODE_PROFILE_POSITION: 0x01,
    MODE_HOMING: 0x20,
    MODE_INTERPOLATED_POSITION: 0x40,
    MODE_CYCLIC_SYNC_POSITION: 0x80,
}

# A few CiA 402 / CiA 301 error codes (0x603F, EMCY), for a readable fault text.
ERROR_TEXT: dict[int, str] = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2310: "continuous overcurrent",
    0x3210: "DC link overvoltage",
    0x3220: "DC link undervoltage",
    0x4210: "excess temperature (device)",
    0x5113: "supply voltage low",
    0x6100: "internal software error",
    0x7305: "incremental sensor 1 fault (encoder)",
    0x8110: "CAN overrun",
    0x8130: "life guard or heartbeat error",
    0x8611: "following error",
    0x8612: "reference limit (software position limit)",
}

SYNC_COB_ID = 0x80  # CiA 301 default COB-ID of the SYNC message
HEARTBEAT_COB_BASE = 0x700  # CiA 301: a node's heartbeat goes out on 0x700 + node id (one byte: NMT state)

# Abort connection option codes (0x6007), CiA 402-2.
ABORT_NO_ACTION = 0
ABORT_FAULT = 1
ABORT_DISABLE_VOLTAGE = 2
ABORT_QUICK_STOP = 3

EMCY_HEARTBEAT = 0x8130  # CiA 301 error code: life guard or heartbeat error


def consumer_heartbeat(producer_id: int, time_ms: int) -> int:
    """The 0x1016 entry that watches node ``producer_id``'s heartbeat with a consumer time [ms]."""
    return (producer_id & 0x7F) << 16 | (time_ms & 0xFFFF)


NMT_OPERATIONAL = 5
NMT_PRE_OPERATIONAL = 127
NMT_BOOT_UP = 0


def state_name(statusword: int) -> str:
    """The CiA 402 drive state a statusword reports ("UNKNOWN" if none matches)."""
    for name, (mask, value) in STATE_MASKS.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def command_name(controlword: int) -> str:
    """The device control command a controlword's bits 0..3 encode (a key of ``COMMAND_MASKS``)."""
    for name, (mask, value) in COMMAND_MASKS.items():
        if controlword & mask == value:
            return name
    raise AssertionError(f"no command matches controlword 0x{controlword:04X}")  # the masks cover bits 0..3


def error_text(code: int) -> str:
    """``"0x8611 (following error)"``: an error code with its meaning when known."""
    desc = ERROR_TEXT.get(code)
    if desc is None:
        desc = "manufacturer-specific" if code >= 0xFF00 else "see the drive manual"
    return f"0x{code:04X} ({desc})"


def eds_path() -> Path:
    """Path of the shipped CiA 402 object dictionary (``cia402_cable.eds``)."""
    return Path(str(resources.files("workstation.hardware").joinpath("cia402_cable.eds")))
