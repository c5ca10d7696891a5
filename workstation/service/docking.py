"""Docked start configurations of the screw holes, cached per process (closed-form UR5 IK, ~1 ms)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from workstation.control import dock
from workstation.core import DEFAULT_ANATOMY, Anatomy, FloatArray
from workstation.kinematics import RobotModel, load_default

#: Default straight shaft beyond the screw hole at docking [m] (the seed scenario's 4 cm).
DEFAULT_INSERTION_M = 0.04


@lru_cache(maxsize=16)
def _dock_cached(hole_index: int, insertion_m: float, anatomy: Anatomy) -> tuple[float, ...]:
    robot = RobotModel(load_default())
    h = anatomy.holes()[hole_index]
    return tuple(dock(robot, np.asarray(h.point_m), np.asarray(h.axis), insertion_m).q.tolist())


def docked_q(
    hole_index: int, insertion_m: float = DEFAULT_INSERTION_M, anatomy: Anatomy = DEFAULT_ANATOMY
) -> FloatArray:
    """Docked configuration for a screw hole (closed-form IK, ~1 ms; cached per process). Shape (7,)."""
    return np.array(_dock_cached(hole_index, insertion_m, anatomy))
