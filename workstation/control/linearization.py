"""``StepContext``: one linearization point of the control step, shared by the tasks and the constraints."""

from __future__ import annotations

from typing import NamedTuple

from workstation.core import FloatArray
from workstation.kinematics import ClosestPoint, CoupledState


class StepContext(NamedTuple):
    """Everything a constraint or a task may need at one linearization point (world frame, SI).

    Attributes:
        q: the linearization point. Shape (7,).
        q_start: the configuration at the start of the control period (velocity budgets are
            counted from it when a period is re-linearized several times). Shape (7,).
        tip_start_m: the model tip at the start of the period [m]. Shape (3,).
        dt_s: control period [s].
        state: coupled kinematics at ``q``.
        closest: shaft point closest to the RCM point, at ``q``.
        rcm_m: the RCM point ``r`` [m]. Shape (3,).
        entry_axis: unit axis of the entry, pointing into the body. Shape (3,).
        E: unit directions ``e_1, e_2`` perpendicular to the shaft axis, ``e_1`` the projection of
            a direction fixed per entry (``rcm.perpendicular_basis``). Shape (2, 3).
        target_m: the period's tip target [m] (None when not known). Shape (3,).
    """

    q: FloatArray
    q_start: FloatArray
    tip_start_m: FloatArray
    dt_s: float
    state: CoupledState
    closest: ClosestPoint
    rcm_m: FloatArray
    entry_axis: FloatArray
    E: FloatArray
    target_m: FloatArray | None = None
