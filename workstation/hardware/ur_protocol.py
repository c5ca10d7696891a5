"""UR controller wire constants shared by the ur_rtde arm driver and its peer.

The controller's TCP ports, the RTDE package types and field dictionary (RTDE guide), the robot
mode, safety mode and runtime state codes, and the register protocol of the control script
ur_rtde 1.6.5 uploads (its command ids on ``input_int_register_0``, its handshake on
``output_int_register_0``).
"""

from __future__ import annotations

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
SCRIPT_PORT = 30003
"""The real-time interface; ur_rtde sends its control script (URScript) here."""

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


# Robot mode, safety mode and runtime state codes (RTDE guide / ur_rtde).
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_POWER_ON = 4
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2

ROBOT_MODES = {
    -1: "no_controller",
    0: "disconnected",
    1: "confirm_safety",
    2: "booting",
    3: "power_off",
    4: "power_on",
    5: "idle",
    6: "backdrive",
    7: "running",
    8: "updating_firmware",
}
"""RTDE ``robot_mode`` codes → names (the dashboard's names in upper case)."""

SAFETY_MODES = {
    1: "normal",
    2: "reduced",
    3: "protective_stop",
    4: "recovery",
    5: "safeguard_stop",
    6: "system_emergency_stop",
    7: "robot_emergency_stop",
    8: "violation",
    9: "fault",
    10: "validate_joint_id",
    11: "undefined_safety_mode",
    12: "automatic_mode_safeguard_stop",
    13: "system_three_position_enabling_stop",
}
"""RTDE ``safety_mode`` codes → names (the dashboard's names in upper case)."""

RUNTIME_STATES = {0: "stopping", 1: "stopped", 2: "playing", 3: "pausing", 4: "paused", 5: "resuming"}
"""RTDE ``runtime_state`` codes → names."""


def robot_mode_name(code: int) -> str:
    """Name of an RTDE ``robot_mode`` code (``"unknown_N"`` if not listed)."""
    return ROBOT_MODES.get(int(code), f"unknown_{int(code)}")


def safety_mode_name(code: int) -> str:
    """Name of an RTDE ``safety_mode`` code (``"unknown_N"`` if not listed)."""
    return SAFETY_MODES.get(int(code), f"unknown_{int(code)}")


# ur_rtde 1.6.5 control-script command ids (from the script it uploads) and its register handshake.
CMD_NONE = 0
CMD_SERVOJ = 11
CMD_SERVO_STOP = 16
CMD_PROTECTIVE_STOP = 31  # triggerProtectiveStop(): the script calls protective_stop()
CMD_SET_WATCHDOG = 35
CMD_STOP_SCRIPT = 255
# Commands the script treats as real-time: processed, then "ready" again, no "done"/clear cycle.
REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
SCRIPT_READY = 1
SCRIPT_DONE = 2
