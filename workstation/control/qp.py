"""The control QP and its fixed-shape piqp solver.

The problem (report eq. 7, with ``Δpos = desired − actual``, brief §4):

    Δq* = argmin ‖J Δq − Δpos‖² + ‖W Δq‖²
          s.t.  lo ≤ G Δq ≤ hi,   x_lo ≤ Δq ≤ x_hi

is built in SI units (``QpProblem``) apart from being solved (style: build apart from solving,
so it can be tested without a solver). ``PiqpSolver`` then solves it in *millimetres*: with
``x = 1000 Δq`` (mrad, mm of cable) the objective reads ``‖J x − Δpos_mm‖² + ‖W x‖²`` and the
rows ``G x ≤ 1000 h``. In SI the cost is tiny and piqp's default tolerances stop well short of
the optimum; in mm it solves to the tolerances set below (checked against an exact KKT solution
in the tests).

piqp solves ``min ½ xᵀ P x + cᵀ x`` with ``P = JᵀJ + WᵀW``, ``c = −Jᵀ Δpos`` (half the cost). The solver is
set up once for a shape (n = 7 variables, k rows) and ``update``\\d every frame.
"""

from __future__ import annotations

import enum
import time
from typing import NamedTuple

import numpy as np
import piqp

from workstation.core import FloatArray

#: Scale from SI (m, rad) to the solver's units (mm, mrad).
SCALE = 1000.0


class QpStatus(enum.StrEnum):
    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICS = "numerics"
    INVALID = "invalid"


class QpProblem(NamedTuple):
    """One frame's QP in SI units.

    Attributes:
        J: stacked task Jacobian; rows 0–2 the tip position, further rows weighted secondary
            tasks. Shape (t, n) [m/rad, m/m].
        dpos: desired task displacement, rows 0–2 the tip's ``Δpos`` [m]. Shape (t,).
        W: diagonal of the weight matrix. Shape (n,) [m/rad, m/m]: a weight w on a joint makes
            1 rad of its motion cost as much as w metres of tip error.
        G, lo, hi: rows ``lo ≤ G Δq ≤ hi``. Shapes (k, n), (k,), (k,); ±inf allowed in lo/hi.
        x_lo, x_hi: step bounds. Shape (n,) each.
    """

    J: FloatArray
    dpos: FloatArray
    W: FloatArray
    G: FloatArray
    lo: FloatArray
    hi: FloatArray
    x_lo: FloatArray
    x_hi: FloatArray

    @property
    def n(self) -> int:
        return self.J.shape[1]

    @property
    def k(self) -> int:
        return self.G.shape[0]

    def objective(self, dq: FloatArray) -> float:
        """``‖J Δq − Δpos‖² + ‖W Δq‖²`` [m²]."""
        e = self.J @ dq - self.dpos
        w = self.W * dq
        return float(e @ e + w @ w)

    def max_violation(self, dq: FloatArray) -> float:
        """Largest violation of any row or bound by ``dq`` [SI units of the row]."""
        g = self.G @ dq
        v = np.concatenate((self.lo - g, g - self.hi, self.x_lo - dq, dq - self.x_hi))
        m = float(v.max())
        return m if m > 0.0 or m != m else 0.0  # NaN propagates

    def scaled(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(P, c, G, h_l, h_u, x_l, x_u)`` in the solver's units (mm, mrad), Fortran order."""
        # piqp takes ±inf bounds as "unbounded".
        # ½ xᵀ P x + cᵀ x with P = JᵀJ + W², c = −Jᵀ Δpos_mm: half of the cost, same minimizer.
        J = self.J
        P = J.T @ J
        P.ravel()[:: P.shape[0] + 1] += self.W * self.W
        c = (-SCALE * self.dpos) @ J
        return (
            P.T,  # symmetric: its transpose is the Fortran-ordered view piqp takes without a copy
            c,
            np.asfortranarray(self.G),
            self.lo * SCALE,
            self.hi * SCALE,
            self.x_lo * SCALE,
            self.x_hi * SCALE,
        )


class QpResult(NamedTuple):
    """Outcome of one solve. ``dq`` is all zeros unless ``status`` is SOLVED."""

    status: QpStatus
    dq: FloatArray
    iterations: int
    solve_us: float
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is QpStatus.SOLVED


_STATUS = {
    piqp.PIQP_SOLVED: QpStatus.SOLVED,
    piqp.PIQP_PRIMAL_INFEASIBLE: QpStatus.INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: QpStatus.INFEASIBLE,
    piqp.PIQP_MAX_ITER_REACHED: QpStatus.MAX_ITER,
    piqp.PIQP_NUMERICS: QpStatus.NUMERICS,
}


class PiqpSolver:
    """piqp's dense solver kept at one problem shape: ``setup`` once, ``update`` per frame.

    Args:
        n: number of variables.
        k: number of rows in G.
        max_iter: iteration cap; a capped solve is reported, never applied.
        feasibility_tol_m: a "solved" answer whose rows are violated by more than this [m or
            rad] is rejected as NUMERICS.
    """

    def __init__(self, n: int, k: int, max_iter: int = 60, feasibility_tol_m: float = 1e-7) -> None:
        self.n = n
        self.k = k
        self.feasibility_tol_m = feasibility_tol_m
        self._max_iter = max_iter
        self._solver: piqp.DenseSolver | None = None

    def _new_solver(self) -> piqp.DenseSolver:
        s = piqp.DenseSolver()
        s.settings.max_iter = self._max_iter
        s.settings.eps_abs = 1e-9
        s.settings.eps_rel = 1e-10
        s.settings.verbose = False
        # The problem's scaling changes little from frame to frame: keep the preconditioner.
        s.settings.preconditioner_reuse_on_update = True
        return s

    def solve(self, prob: QpProblem) -> QpResult:
        t0 = time.perf_counter()
        zero = np.zeros(self.n)
        if prob.n != self.n or prob.k != self.k:
            return QpResult(
                QpStatus.INVALID,
                zero,
                0,
                0.0,
                f"problem shape (n={prob.n}, k={prob.k}) differs from the solver's (n={self.n}, k={self.k})",
            )
        P, c, G, h_l, h_u, x_l, x_u = prob.scaled()
        # P comes from J as c does, and any NaN or ∞ in J or Δpos reaches c (0 · NaN is NaN).
        if not np.isfinite(c.sum() + G.sum()):
            return QpResult(QpStatus.INVALID, zero, 0, 0.0, "non-finite Jacobian, target or row in the QP")
        # The bounds are not pre-checked on the hot path: piqp reports contradictory bounds as
        # infeasible, and a NaN bound makes the residual check below fail.
        status, x, iters = self.run(P, c, G, h_l, h_u, x_l, x_u, True)
        if status is not QpStatus.SOLVED:
            return QpResult(status, zero, iters, (time.perf_counter() - t0) * 1e6, f"piqp: {status.value}")
        dq = x / SCALE
        viol = prob.max_violation(dq)
        elapsed = (time.perf_counter() - t0) * 1e6
        if not (viol <= self.feasibility_tol_m):  # also rejects NaN
            self.reset()
            return QpResult(QpStatus.NUMERICS, zero, iters, elapsed, f"solution violates a row by {viol:.3g}")
        return QpResult(QpStatus.SOLVED, dq, iters, elapsed)

    def run(
        self,
        P: FloatArray,
        c: FloatArray,
        G: FloatArray,
        h_l: FloatArray,
        h_u: FloatArray,
        x_l: FloatArray,
        x_u: FloatArray,
        bounds_changed: bool,
    ) -> tuple[QpStatus, FloatArray, int]:
        """piqp on arrays in its units and layout (``QpProblem.scaled``): ``(status, x [mm, mrad], iterations)``.

        The first call (and the first after a failure) sets the solver up; later calls update it,
        leaving out ``x_l``, ``x_u`` unless ``bounds_changed`` (piqp keeps the last ones). ``x`` is
        piqp's, valid when solved; the caller checks it against the rows.
        """
        solver = self._solver
        if solver is None:
            solver = self._solver = self._new_solver()
            solver.setup(P, c, None, None, G, h_l, h_u, x_l, x_u)
        elif bounds_changed:  # positional: piqp's keywords cost a microsecond
            solver.update(P, c, None, None, G, h_l, h_u, x_l, x_u)
        else:
            solver.update(P, c, None, None, G, h_l, h_u)
        status = _STATUS.get(solver.solve(), QpStatus.NUMERICS)
        res = solver.result
        if status is not QpStatus.SOLVED:
            # Start afresh next frame: a solver that failed may carry bad internal state.
            self._solver = None
        return status, res.x, int(res.info.iter)

    def reset(self) -> None:
        """Set the solver up afresh on the next call (after a rejected answer)."""
        self._solver = None
