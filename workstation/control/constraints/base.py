"""The contract every constraint follows (style: one constraint per file, each owns its rows).

A constraint is linearized around the current configuration ``q`` and restricts the step
``Δq`` (shape (7,): 6 UR5 joints [rad], cable [m]) either as two-sided rows

    lo ≤ G · Δq ≤ hi          G: shape (k, 7), lo/hi: shape (k,), SI units,

or as a box ``lo ≤ Δq ≤ hi`` (shape (7,) each). Infinite entries mean "no bound". Each
constraint has a fixed number of rows for a given configuration of it, so the QP keeps one
shape every frame. When the current state already violates a bound (after a disturbance, or
numerically), the bound is relaxed to "do not get worse": the constraint never demands a jump.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from workstation.core.types import FloatArray
from workstation.kinematics.coupled import ClosestPoint, CoupledState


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


class Rows(NamedTuple):
    """Two-sided linear rows ``lo ≤ G Δq ≤ hi``."""

    G: FloatArray
    lo: FloatArray
    hi: FloatArray


class Box(NamedTuple):
    """Bounds on the step itself, ``lo ≤ Δq ≤ hi``. Shape (7,) each."""

    lo: FloatArray
    hi: FloatArray


class RowConstraint(Protocol):
    name: str

    @property
    def n_rows(self) -> int: ...

    def rows(self, ctx: StepContext) -> Rows: ...


class BoxConstraint(Protocol):
    name: str

    def box(self, ctx: StepContext) -> Box: ...


def relax_lo(lo: FloatArray | float) -> FloatArray:
    """A lower bound on a change that the current state already violates (``lo > 0``) becomes 0."""
    return np.minimum(lo, 0.0)


def relax_hi(hi: FloatArray | float) -> FloatArray:
    """An upper bound on a change that the current state already violates (``hi < 0``) becomes 0."""
    return np.maximum(hi, 0.0)
