"""Kinematics: the UR5 DH model, the fitted snake and its backbone, the physical snake (plant),
the coupled 7-DoF robot model, and the calibration that fits the snake model to data.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "BodyPoints": "backbone",
    "CableHysteresis": "hysteresis",
    "CharacterizationData": "calibration",
    "ClosestPoint": "coupled",
    "CoupledState": "coupled",
    "DirectionalSnakeModel": "snake",
    "HysteresisParams": "hysteresis",
    "JOINT_NAMES": "ur5",
    "KinematicsError": "coupled",
    "PlantParams": "snake_physics",
    "Q_SDM_MAX_M": "snake",
    "RobotModel": "coupled",
    "SnakeModel": "snake",
    "SnakeModelError": "snake",
    "SnakePlant": "snake_physics",
    "Arc": "backbone",
    "ToolClosest": "backbone",
    "arc_point": "backbone",
    "backbone_arc": "backbone",
    "ToolGeometry": "coupled",
    "body_points": "backbone",
    "calibrate_main": "calibration",
    "fit_data": "calibration",
    "load_characterization": "calibration",
    "load_default": "snake",
    "load_snake_model": "snake",
    "tool_closest": "backbone",
    "tool_distance": "backbone",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.kinematics.backbone import (
        Arc,
        BodyPoints,
        ToolClosest,
        arc_point,
        backbone_arc,
        body_points,
        tool_closest,
        tool_distance,
    )
    from workstation.kinematics.calibration import CharacterizationData, calibrate_main, fit_data, load_characterization
    from workstation.kinematics.coupled import ClosestPoint, CoupledState, KinematicsError, RobotModel, ToolGeometry
    from workstation.kinematics.hysteresis import CableHysteresis, HysteresisParams
    from workstation.kinematics.snake import (
        Q_SDM_MAX_M,
        DirectionalSnakeModel,
        SnakeModel,
        SnakeModelError,
        load_default,
        load_snake_model,
    )
    from workstation.kinematics.snake_physics import PlantParams, SnakePlant
    from workstation.kinematics.ur5 import JOINT_NAMES
