"""Simulated robot driver: the UR5 reaches each commanded configuration exactly; the snake is the plant.

The arm joints follow ``command(q)`` at once (an ideal position servo, as in the headless
simulation); the tip is the *physical* snake's tip (``snake_physics.SnakePlant``) placed by the
UR5 DH model, ``T_world_snakebase(q) · p_base_tip(plant)`` — not the fitted model the controller
knows. Only the control loop calls ``read`` / ``command`` (one writer of robot state).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from workstation.headless.simulate import plant_tip_world
from workstation.kinematics.coupled import CoupledRobot
from workstation.kinematics.snake_physics import SnakePlant

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DriverState:
    """What the driver measured.

    Attributes:
        q: configuration, 6 UR5 joints [rad] + cable displacement [m]. Shape (7,), read-only.
        tip_m: tip of the physical snake in the world [m]. Shape (3,), read-only.
    """

    q: FloatArray
    tip_m: FloatArray


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


class SimDriver:
    """Ideal position-servo arm + plant snake.

    Args:
        robot: coupled kinematics (only its UR5 + tool geometry is used to place the plant's tip).
        q0: initial configuration. Shape (7,).
        plant: the physical snake (a new default ``SnakePlant`` if None).
    """

    def __init__(self, robot: CoupledRobot, q0: FloatArray, plant: SnakePlant | None = None) -> None:
        self.robot = robot
        self.plant = plant or SnakePlant()
        self.commands = 0
        self._state = self._measure(np.asarray(q0, dtype=float))

    def _measure(self, q: FloatArray) -> DriverState:
        return DriverState(q=_frozen(q), tip_m=_frozen(plant_tip_world(self.robot, self.plant, q)))

    def read(self) -> DriverState:
        """The current measured state."""
        return self._state

    def command(self, q: FloatArray) -> None:
        """Move to ``q`` (reached before the next ``read``)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"command must be 7 finite numbers, got {q}")
        self.commands += 1
        self._state = self._measure(q)
