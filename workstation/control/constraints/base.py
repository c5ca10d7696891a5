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


class Fixture(RowConstraint, Protocol):
    """A virtual fixture: rows each period, plus what the controller does around the solve.

    ``project`` moves a target beyond the fixture's wall to the nearest allowed point (the tip
    slides along the wall toward it instead of pushing into it) and names the rows that moved it;
    ``excess_m`` says how far the
    model state at ``q`` is past the fixture's limit (> 0: past it), for the post-solve check that
    shortens a step the linearization let through; ``clearance_m`` is the tip's distance from the
    fixture's wall (> 0 on the allowed side); ``bound_names`` names the rows (``planes[1]``).
    """

    def project(self, target_m: FloatArray) -> tuple[FloatArray, list[str]]: ...

    def excess_m(self, q: FloatArray, tip_m: FloatArray) -> float: ...

    def clearance_m(self, tip_m: FloatArray) -> float: ...

    def row_names(self) -> list[str]: ...


#: Rows of the fixtures keep this much inside their limit, for the second-order error of a step [m].
FIXTURE_LINEARIZATION_M = 2e-5
#: A state past a fixture's limit must come back at least this much per step (no jump) [m].
FIXTURE_RECOVERY_M = 1e-5
#: A fixture's rows act within this distance of its limit (farther, one step cannot reach it) [m].
FIXTURE_ACTIVATION_M = 2e-3
#: The upper bound of a fixture row that is off: finite (piqp zeroes rows with both bounds infinite,
#: and says so every solve), never reached with the row's zero coefficients [m].
FIXTURE_OFF_M = 1.0
