"""The contract every task of the control QP follows (one task per file, each owns its rows).

The QP minimizes a sum of task costs in the step ``Δq`` (shape (7,): 6 UR5 joints [rad], cable
[m]), each linearized at ``q`` from the constraints' ``StepContext``. A row task gives weighted rows

    f(Δq) = ‖A Δq − b‖²          A: shape (k, 7), b: shape (k,), the weight folded into both,

a diagonal task the weights ``w`` of ``f(Δq) = ‖diag(w) Δq‖²``. Their sum is twice
``½ Δqᵀ H Δq + cᵀ Δq`` (+ const) with ``H = Σ AᵀA + diag(Σ w²)``, ``c = −Σ Aᵀ b`` (what
``qp.QpProblem`` gives the solver from the stacked rows). Each task has a fixed number of rows
and keeps its arrays: it updates them in place, so what ``rows`` returns is overwritten by the
next call. Why rows rather than per-task ``(H, c)``: ``docs/controller.md``.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from workstation.control.linearization import StepContext
from workstation.core import FloatArray


class TaskRows(NamedTuple):
    """Weighted least-squares rows: the cost ``‖A Δq − b‖²``. Shapes (k, 7) and (k,)."""

    A: FloatArray
    b: FloatArray


class RowTask(Protocol):
    name: str

    @property
    def n_rows(self) -> int: ...

    def rows(self, ctx: StepContext) -> TaskRows: ...


class DiagonalTask(Protocol):
    name: str

    def weights(self, ctx: StepContext) -> FloatArray: ...
