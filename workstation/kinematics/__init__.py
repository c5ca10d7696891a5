"""Kinematics: the UR5 DH model, the fitted snake model and the physical snake (plant), the
coupled 7-DoF robot model, and the calibration that fits the snake model to data.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "CharacterizationData": "calibration",
    "ClosestPoint": "coupled",
    "CoupledState": "coupled",
    "JOINT_NAMES": "ur5",
    "KinematicsError": "coupled",
    "PlantParams": "snake_physics",
    "Q_SDM_MAX_M": "snake",
    "RobotModel": "coupled",
    "SnakeModel": "snake",
    "SnakeModelError": "snake",
    "SnakePlant": "snake_physics",
    "ToolGeometry": "coupled",
    "calibrate_main": "calibration",
    "fit_data": "calibration",
    "load_characterization": "calibration",
    "load_default": "snake",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.kinematics.calibration import CharacterizationData, calibrate_main, fit_data, load_characterization
    from workstation.kinematics.coupled import ClosestPoint, CoupledState, KinematicsError, RobotModel, ToolGeometry
    from workstation.kinematics.snake import Q_SDM_MAX_M, SnakeModel, SnakeModelError, load_default
    from workstation.kinematics.snake_physics import PlantParams, SnakePlant
    from workstation.kinematics.ur5 import JOINT_NAMES
