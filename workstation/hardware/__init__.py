"""Robot drivers: the UR5 arm (ur_rtde) and the cable motor (CANopen), simulated or real, and
``RobotIO``, the pair as the loop reads and commands it; ``ur_protocol``, ``cia402``: the wire protocols.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "ArmDriver": "base",
    "ArmState": "base",
    "CableConfig": "cable_config",
    "CableDriver": "base",
    "CableState": "base",
    "CanopenCable": "cable_canopen",
    "ConfigError": "config",
    "HardwareConfig": "config",
    "LinkState": "base",
    "RobotIO": "robot_io",
    "SimArm": "sim",
    "SimCable": "sim",
    "UrArmConfig": "ur_arm_config",
    "UrRtdeArm": "ur_arm",
    "load_hardware_config": "config",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.hardware.base import ArmDriver, ArmState, CableDriver, CableState, LinkState
    from workstation.hardware.cable_canopen import CanopenCable
    from workstation.hardware.cable_config import CableConfig
    from workstation.hardware.config import ConfigError, HardwareConfig, load_hardware_config
    from workstation.hardware.robot_io import RobotIO
    from workstation.hardware.sim import SimArm, SimCable
    from workstation.hardware.ur_arm import UrRtdeArm
    from workstation.hardware.ur_arm_config import UrArmConfig
