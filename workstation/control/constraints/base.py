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

from workstation.control.linearization import StepContext
from workstation.core import FloatArray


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
