"""Fit the report's snake model (``snake.SnakeModel``) to tip characterization data.

Data: CSV columns ``q_sdm_m, tip_x_m, tip_y_m, tip_z_m`` (SI, snake base frame; ``#`` comments
and an ``l_hat`` column are ignored). Fitted in millimetres for conditioning, stored in SI:

1. β by linear least squares of ``p_x`` on the measured x (the Bernstein basis is linear);
2. the sum of sines on ``(p_x(q), z)`` by variable projection over a grid of frequency triples,
   the best few polished by bounded nonlinear least squares;
3. all parameters refined jointly on the x and z residuals.

The order ``n`` is the smallest of 2..8 whose K-fold held-out error is within one standard
error of the best. Residuals are 3-D tip distances in mm. Details: ``docs/kinematics.md``.

Data recorded in order with a ``direction`` column (``workstation characterize``: loading and
unloading sweeps) give a direction-dependent model (``fit_directional``): the cable's backlash,
friction width and transition (``hysteresis``) by a search on the x residual, then the curve of
the bend's cable coordinate as above.
"""

from __future__ import annotations

import csv
import itertools
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares, minimize

from workstation.core import FloatArray
from workstation.kinematics.hysteresis import CableHysteresis, HysteresisParams
from workstation.kinematics.snake import Q_SDM_MAX_M, SNAKE_LENGTH_M, DirectionalSnakeModel, SnakeModel

REQUIRED_COLUMNS = ("q_sdm_m", "tip_x_m", "tip_y_m", "tip_z_m")
#: Fewest usable rows: 3 sines (9 parameters) + up to 9 Bernstein coefficients, plus margin.
MIN_ROWS = 20
ORDERS = tuple(range(2, 9))
N_SINES = 3
K_FOLDS = 5
#: Accepted excursion of q outside [0, q_max] in the data [m].
_Q_TOL_M = 1e-6
_CV_SEED = 0
#: Function-evaluation budgets of the nonlinear least-squares stages.
_SCREEN_NFEV = 60
_POLISH_NFEV = 400


class CharacterizationError(ValueError):
    """The characterization data are missing, malformed or insufficient."""


@dataclass(frozen=True)
class CharacterizationData:
    """Tip measurements. All arrays shape (m,), SI units [m]."""

    q_sdm_m: FloatArray
    tip_x_m: FloatArray
    tip_y_m: FloatArray
    tip_z_m: FloatArray
    source: str = ""
    #: +1 loading / −1 unloading per row (rows in the order measured), if the data have the column.
    direction: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.q_sdm_m.shape[0])


@dataclass(frozen=True)
class FitReport:
    """Fit figures. Distances are 3-D tip distances [mm].

    Attributes:
        order: chosen Bernstein order n.
        rms_residual_mm: RMS of the fitted model's tip distance to the data.
        max_residual_mm: largest such distance.
        heldout_rms_mm: K-fold held-out RMS tip distance per candidate order.
        best_heldout_order: the order with the smallest held-out error (n*).
        n_samples: rows used.
    """

    order: int
    rms_residual_mm: float
    max_residual_mm: float
    heldout_rms_mm: dict[int, float]
    best_heldout_order: int
    n_samples: int


# -- data ----------------------------------------------------------------------------------------
def load_characterization(csv_path: str | Path, q_max_m: float = Q_SDM_MAX_M) -> CharacterizationData:
    """Read and validate a characterization CSV.

    Raises:
        CharacterizationError: missing file, missing column, non-numeric or non-finite value,
            fewer than ``MIN_ROWS`` rows, q outside ``[0, q_max]``, or too narrow a q range.
    """
    path = Path(csv_path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CharacterizationError(f"data file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CharacterizationError(f"cannot read data file {path}: {exc}") from None
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip() and line[0] != "#"]
    if not lines:
        raise CharacterizationError(f"{path}: no header line (expected {','.join(REQUIRED_COLUMNS)})")
    rows = list(csv.reader([line for _, line in lines]))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise CharacterizationError(f"{path}: missing column(s) {', '.join(missing)} (header: {','.join(header)})")
    with_direction = "direction" in header
    columns = (*REQUIRED_COLUMNS, "direction") if with_direction else REQUIRED_COLUMNS
    index = [header.index(c) for c in columns]
    values = np.empty((len(rows) - 1, len(columns)))
    for r, (row, (line_no, _)) in enumerate(zip(rows[1:], lines[1:], strict=True)):
        if len(row) != len(header):
            raise CharacterizationError(f"{path}:{line_no}: expected {len(header)} fields, got {len(row)}")
        for j, col in enumerate(index):
            cell = row[col].strip()
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v) or (columns[j] == "direction" and v not in (-1.0, 1.0)):
                name = columns[j]
                what = "+1 or -1" if name == "direction" else "a finite number"
                raise CharacterizationError(f"{path}:{line_no}: column {name} is not {what}: {cell!r}")
            values[r, j] = v
    if values.shape[0] < MIN_ROWS:
        raise CharacterizationError(f"{path}: only {values.shape[0]} data rows, need at least {MIN_ROWS}")
    q = values[:, 0]
    if q.min() < -_Q_TOL_M or q.max() > q_max_m + _Q_TOL_M:
        raise CharacterizationError(
            f"{path}: q_sdm_m must lie in [0, {q_max_m}] m, found [{q.min():.6g}, {q.max():.6g}]"
        )
    if q.max() - q.min() < 0.5 * q_max_m:
        raise CharacterizationError(
            f"{path}: q_sdm_m covers only [{q.min() * 1e3:.3g}, {q.max() * 1e3:.3g}] mm; "
            f"need at least half of [0, {q_max_m * 1e3:.3g}] mm"
        )
    return CharacterizationData(
        q_sdm_m=np.clip(q, 0.0, q_max_m),
        tip_x_m=values[:, 1].copy(),
        tip_y_m=values[:, 2].copy(),
        tip_z_m=values[:, 3].copy(),
        source=str(path),
        direction=values[:, 4].copy() if with_direction else None,
    )


# -- model pieces (millimetres) ------------------------------------------------------------------
def _bernstein_basis(t: FloatArray, n: int) -> FloatArray:
    """Shape (m, n+1): ``C(n, k) t^k (1 − t)^(n−k)``."""
    k = np.arange(n + 1)
    binom = np.array([math.comb(n, int(j)) for j in k], dtype=float)
    return binom * t[:, None] ** k * (1.0 - t[:, None]) ** (n - k)


def _sines(px: FloatArray, s: FloatArray) -> FloatArray:
    """``Σ a_i sin(b_i px + c_i)`` for ``s = [a_1, b_1, c_1, a_2, …]``."""
    a, b, c = s[0::3], s[1::3], s[2::3]
    return np.sin(np.outer(px, b) + c) @ a


def _sines_jac(px: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Jacobian of ``_sines`` w.r.t. ``s`` (shape (m, 3·N)) and w.r.t. ``px`` (shape (m,))."""
    a, b, c = s[0::3], s[1::3], s[2::3]
    arg = np.outer(px, b) + c
    sn, cs = np.sin(arg), np.cos(arg)
    jac = np.empty((px.shape[0], s.shape[0]))
    jac[:, 0::3] = sn
    jac[:, 1::3] = cs * a * px[:, None]
    jac[:, 2::3] = cs * a
    return jac, cs @ (a * b)


def _canonical(s: FloatArray) -> FloatArray:
    """Same function, canonical parameters: a_i ≥ 0, c_i ∈ (−π, π], sorted by b_i."""
    triples = []
    for a, b, c in s.reshape(-1, 3):
        if a < 0:
            a, c = -a, c + math.pi
        c = math.atan2(math.sin(c), math.cos(c))
        triples.append((a, b, c))
    triples.sort(key=lambda tr: tr[1])
    return np.array(triples, dtype=float).ravel()


@dataclass(frozen=True)
class _Scale:
    """Problem scale [mm], for frequency grids and bounds."""

    x_span_mm: float
    z_span_mm: float

    @property
    def b_unit(self) -> float:
        """A quarter period over the x span [rad/mm]."""
        return 0.5 * math.pi / self.x_span_mm

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Box for ``[a_i, b_i, c_i]``: |a| ≤ 2·max|z|, 0 ≤ b ≤ 12 quarter periods per span.

        The amplitude bound keeps the fit out of the flat valley of large, mutually
        cancelling sines that a smooth arc otherwise invites.
        """
        a_max = 2.0 * self.z_span_mm
        b_max = 12.0 * self.b_unit
        lo = np.tile([-a_max, 0.0, -4.0 * math.pi], N_SINES)
        hi = np.tile([a_max, b_max, 4.0 * math.pi], N_SINES)
        return lo, hi


def _scale(x_mm: FloatArray, z_mm: FloatArray) -> _Scale:
    return _Scale(
        x_span_mm=max(float(np.ptp(x_mm)), 1e-3),
        z_span_mm=max(float(np.max(np.abs(z_mm))), 1e-3),
    )


def _fit_sines(px: FloatArray, z: FloatArray, scale: _Scale, n_starts: int = 6) -> FloatArray:
    """Fit ``z ≈ Σ a_i sin(b_i px + c_i)`` from several starts; return the best [mm, rad/mm]."""
    lo, hi = scale.bounds()
    factors = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
    scored: list[tuple[float, FloatArray]] = []
    for combo in itertools.combinations(factors, N_SINES):
        b = np.array(combo) * scale.b_unit
        design = np.hstack([np.sin(np.outer(px, b)), np.cos(np.outer(px, b))])
        coef, *_ = np.linalg.lstsq(design, z, rcond=None)
        p, r = coef[:N_SINES], coef[N_SINES:]  # a cos c, a sin c
        a = np.hypot(p, r)
        if np.any(np.abs(a) > hi[0]):
            continue
        c = np.arctan2(r, p)
        s = np.column_stack([a, b, c]).ravel()
        cost = float(np.sum((_sines(px, s) - z) ** 2))
        scored.append((cost, s))
    scored.sort(key=lambda item: item[0])
    if not scored:  # pragma: no cover - the grid always has admissible members for sane data
        scored = [(0.0, np.tile([scale.z_span_mm, scale.b_unit, 0.5 * math.pi], N_SINES))]

    def run(s0: FloatArray, max_nfev: int) -> tuple[float, FloatArray]:
        res = least_squares(
            lambda s: _sines(px, s) - z,
            np.clip(s0, lo + 1e-9, hi - 1e-9),
            jac=lambda s: _sines_jac(px, s)[0],
            bounds=(lo, hi),
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
        )
        return float(res.cost), res.x

    # Screen the starts with a short budget, then polish the best one.
    screened = [run(s0, _SCREEN_NFEV) for _, s0 in scored[:n_starts]]
    _, s_best = min(screened, key=lambda item: item[0])
    return run(s_best, _POLISH_NFEV)[1]


def _fit_mm(
    q_mm: FloatArray,
    x_mm: FloatArray,
    z_mm: FloatArray,
    n: int,
    q_max_mm: float,
    scale: _Scale,
    n_starts: int = 6,
    sines0: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Full pipeline for one order ``n``. Returns ``(β [mm], sines [a mm, b rad/mm, c rad])``.

    ``sines0`` (optional) replaces the multistart sine fit of stage 2 as the starting point of
    the joint refinement (used by cross-validation, which fits the sines once per fold).
    """
    t = 1.0 - q_mm / q_max_mm
    basis = _bernstein_basis(t, n)
    beta0, *_ = np.linalg.lstsq(basis, x_mm, rcond=None)
    s0 = _fit_sines(basis @ beta0, z_mm, scale, n_starts) if sines0 is None else sines0
    lo_s, hi_s = scale.bounds()
    nb = n + 1
    lo = np.concatenate([np.full(nb, -np.inf), lo_s])
    hi = np.concatenate([np.full(nb, np.inf), hi_s])

    def residuals(p: FloatArray) -> FloatArray:
        px = basis @ p[:nb]
        return np.concatenate([px - x_mm, _sines(px, p[nb:]) - z_mm])

    def jacobian(p: FloatArray) -> FloatArray:
        px = basis @ p[:nb]
        js, dz_dpx = _sines_jac(px, p[nb:])
        m = px.shape[0]
        jac = np.zeros((2 * m, nb + js.shape[1]))
        jac[:m, :nb] = basis
        jac[m:, :nb] = dz_dpx[:, None] * basis
        jac[m:, nb:] = js
        return jac

    p0 = np.concatenate([beta0, np.clip(s0, lo_s + 1e-9, hi_s - 1e-9)])
    res = least_squares(
        residuals,
        p0,
        jac=jacobian,
        bounds=(lo, hi),
        method="trf",
        x_scale="jac",
        max_nfev=_POLISH_NFEV,
    )
    return res.x[:nb], _canonical(res.x[nb:])


def _tip_error_mm(
    q_mm: FloatArray,
    x_mm: FloatArray,
    y_mm: FloatArray,
    z_mm: FloatArray,
    beta: FloatArray,
    sines: FloatArray,
    q_max_mm: float,
) -> FloatArray:
    """3-D tip distance between the model and the data [mm]. Shape (m,)."""
    n = beta.shape[0] - 1
    px = _bernstein_basis(1.0 - q_mm / q_max_mm, n) @ beta
    pz = _sines(px, sines)
    return np.sqrt((px - x_mm) ** 2 + y_mm**2 + (pz - z_mm) ** 2)


# -- public API ----------------------------------------------------------------------------------
def fit_data(
    data: CharacterizationData,
    orders: tuple[int, ...] = ORDERS,
    k_folds: int = K_FOLDS,
    q_max_m: float = Q_SDM_MAX_M,
    length_m: float = SNAKE_LENGTH_M,
) -> tuple[SnakeModel, FitReport]:
    """Fit ``SnakeModel`` to validated data, choosing the order by K-fold cross-validation."""
    q_mm = data.q_sdm_m * 1e3
    x_mm, y_mm, z_mm = data.tip_x_m * 1e3, data.tip_y_m * 1e3, data.tip_z_m * 1e3
    q_max_mm = q_max_m * 1e3
    scale = _scale(x_mm, z_mm)
    m = len(data)
    folds = np.random.default_rng(_CV_SEED).permutation(m) % k_folds

    sq_err = {n: np.empty(m) for n in orders}
    n_ref = max(orders)
    for f in range(k_folds):
        train, test = folds != f, folds == f
        qt, xt, zt = q_mm[train], x_mm[train], z_mm[train]
        # Stage 2 once per fold (p_x from the richest order), then stages 1+3 per order.
        basis = _bernstein_basis(1.0 - qt / q_max_mm, n_ref)
        beta_ref, *_ = np.linalg.lstsq(basis, xt, rcond=None)
        sines_fold = _fit_sines(basis @ beta_ref, zt, scale, n_starts=4)
        for n in orders:
            beta, sines = _fit_mm(qt, xt, zt, n, q_max_mm, scale, sines0=sines_fold)
            e = _tip_error_mm(q_mm[test], x_mm[test], y_mm[test], z_mm[test], beta, sines, q_max_mm)
            sq_err[n][test] = e**2
    heldout = {n: float(np.sqrt(np.mean(e2))) for n, e2 in sq_err.items()}
    best_n = min(heldout, key=lambda n: heldout[n])
    chosen = best_n
    for n in sorted(orders):
        d = sq_err[n] - sq_err[best_n]
        if float(np.mean(d)) <= float(np.std(d, ddof=1)) / math.sqrt(m):
            chosen = n
            break

    beta, sines = _fit_mm(q_mm, x_mm, z_mm, chosen, q_max_mm, scale, n_starts=8)
    err = _tip_error_mm(q_mm, x_mm, y_mm, z_mm, beta, sines, q_max_mm)
    report = FitReport(
        order=chosen,
        rms_residual_mm=float(np.sqrt(np.mean(err**2))),
        max_residual_mm=float(np.max(err)),
        heldout_rms_mm=heldout,
        best_heldout_order=best_n,
        n_samples=m,
    )
    meta = {
        "fitted_by": "workstation.kinematics.calibration",
        "data": Path(data.source).name if data.source else "",
        "n_samples": m,
        "order_selection": (
            f"{k_folds}-fold cross-validation over n = {min(orders)}..{max(orders)}; "
            "smallest n within one standard error of the best"
        ),
        "heldout_rms_mm": {str(n): v for n, v in heldout.items()},
        "fit_rms_residual_mm": report.rms_residual_mm,
        "fit_max_residual_mm": report.max_residual_mm,
    }
    model = SnakeModel(
        beta_m=tuple(float(b) * 1e-3 for b in beta),
        sines=tuple((float(a) * 1e-3, float(b) * 1e3, float(c)) for a, b, c in sines.reshape(-1, 3)),
        q_max_m=q_max_m,
        length_m=length_m,
        meta=meta,
    )
    return model, report


def fit_snake_model(csv_path: str | Path) -> tuple[SnakeModel, FitReport]:
    """Load a characterization CSV and fit ``SnakeModel`` to it (see the module docstring).

    Raises:
        CharacterizationError: the data are unusable (see ``load_characterization``).
    """
    return fit_data(load_characterization(csv_path))


@dataclass(frozen=True)
class DirectionalFitReport:
    """Figures of a direction-dependent fit: its curve's ``FitReport`` and the residuals [mm] of the
    one-curve model (fitted to the same data, ignoring the direction) and of the directional one."""

    curve: FitReport
    hysteresis: HysteresisParams
    one_curve_rms_mm: float
    one_curve_max_mm: float
    rms_residual_mm: float
    max_residual_mm: float


def _x_rss(params_mm: FloatArray, q_mm: FloatArray, x_mm: FloatArray, q_max_mm: float, n: int) -> float:
    """RSS [mm²] of ``x`` against the best Bernstein curve of order ``n`` in the bend's cable
    coordinate, with the hysteresis ``(b, h, λ)`` [mm] run along the measured order of ``q``."""
    b, h, lam = (abs(float(v)) for v in params_mm)
    op = CableHysteresis(HysteresisParams(min(b, 5.0) * 1e-3, min(h, 5.0) * 1e-3, min(lam, 5.0) * 1e-3), q_mm[0] * 1e-3)
    q_bend = op.run(q_mm * 1e-3) * 1e3
    basis = _bernstein_basis(1.0 - q_bend / q_max_mm, n)
    beta, *_ = np.linalg.lstsq(basis, x_mm, rcond=None)
    return float(np.sum((basis @ beta - x_mm) ** 2))


def fit_hysteresis(data: CharacterizationData, q_max_m: float = Q_SDM_MAX_M, order: int = 5) -> HysteresisParams:
    """The cable's backlash ``b``, friction width ``h`` and transition ``λ`` (``hysteresis``) that
    best explain the measured x along the recorded sequence: a grid, then Nelder–Mead."""
    q_mm, x_mm, q_max_mm = data.q_sdm_m * 1e3, data.tip_x_m * 1e3, q_max_m * 1e3
    grid = [
        (b, h, r * h)
        for b in (0.0, 0.1, 0.2, 0.3, 0.45)
        for h in (0.0, 0.1, 0.2, 0.3, 0.45, 0.6)
        for r in (0.5, 1.0, 2.0)
        if h > 0 or r == 1.0
    ]
    start = min(grid, key=lambda p: _x_rss(np.array(p), q_mm, x_mm, q_max_mm, order))
    res = minimize(
        _x_rss,
        np.array(start) + 0.01,
        args=(q_mm, x_mm, q_max_mm, order),
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 600},
    )
    b, h, lam = (min(abs(float(v)), 5.0) * 1e-3 for v in res.x)
    return HysteresisParams(b, h, lam if h > 0 else 0.0, q_max_m)


def _one_curve_error_mm(data: CharacterizationData, n: int, q_max_m: float) -> FloatArray:
    """Residuals [mm] of the one-curve model of order ``n`` fitted to ``data`` ignoring the direction
    (the comparison a direction-dependent fit reports). Shape (m,)."""
    q_mm, x_mm, y_mm, z_mm = (a * 1e3 for a in (data.q_sdm_m, data.tip_x_m, data.tip_y_m, data.tip_z_m))
    beta, sines = _fit_mm(q_mm, x_mm, z_mm, n, q_max_m * 1e3, _scale(x_mm, z_mm), n_starts=8)
    return _tip_error_mm(q_mm, x_mm, y_mm, z_mm, beta, sines, q_max_m * 1e3)


def fit_directional(
    data: CharacterizationData,
    orders: tuple[int, ...] = ORDERS,
    k_folds: int = K_FOLDS,
    q_max_m: float = Q_SDM_MAX_M,
) -> tuple[DirectionalSnakeModel, DirectionalFitReport]:
    """The direction-dependent model of data recorded in order (``direction`` column): the
    hysteresis (``fit_hysteresis``), then the curve of the bend's cable coordinate (``fit_data``)."""
    if data.direction is None:
        raise CharacterizationError(
            f"{data.source or 'data'}: no direction column: the rows must be loading and unloading sweeps in order"
        )
    if np.all(data.direction > 0) or np.all(data.direction < 0):
        raise CharacterizationError(
            f"{data.source or 'data'}: only one direction: a direction-dependent fit needs loading and unloading sweeps"
        )
    hyst = fit_hysteresis(data, q_max_m)
    q_bend = CableHysteresis(hyst, float(data.q_sdm_m[0])).run(data.q_sdm_m)
    bent = CharacterizationData(q_bend, data.tip_x_m, data.tip_y_m, data.tip_z_m, data.source)
    curve, rep = fit_data(bent, orders, k_folds, q_max_m)
    one_err = _one_curve_error_mm(data, rep.order, q_max_m)
    err = (
        np.linalg.norm(
            np.array([curve.tip_vector(float(q)) for q in q_bend])
            - np.column_stack([data.tip_x_m, data.tip_y_m, data.tip_z_m]),
            axis=1,
        )
        * 1e3
    )
    report = DirectionalFitReport(
        curve=rep,
        hysteresis=hyst,
        one_curve_rms_mm=float(np.sqrt(np.mean(one_err**2))),
        one_curve_max_mm=float(one_err.max()),
        rms_residual_mm=float(np.sqrt(np.mean(err**2))),
        max_residual_mm=float(err.max()),
    )
    meta = {
        **curve.meta,
        "fitted_by": "workstation.kinematics.calibration.fit_directional",
        "fit_rms_residual_mm": report.rms_residual_mm,
        "fit_max_residual_mm": report.max_residual_mm,
        "one_curve_rms_residual_mm": report.one_curve_rms_mm,
    }
    return DirectionalSnakeModel(curve, hyst, meta), report


def format_directional_report(report: DirectionalFitReport) -> str:
    """The directional fit's figures: the hysteresis, the curve's order table and both residuals."""
    h = report.hysteresis
    return "\n".join(
        [
            f"cable hysteresis: backlash {h.backlash_m * 1e3:.3f} mm, friction width {h.hysteresis_m * 1e3:.3f} mm, "
            f"transition {h.transition_m * 1e3:.3f} mm",
            format_report(report.curve),
            f"one-curve model on the same data (n = {report.curve.order}): RMS {report.one_curve_rms_mm:.4f} mm, "
            f"max {report.one_curve_max_mm:.4f} mm",
            f"direction-dependent model: RMS {report.rms_residual_mm:.4f} mm, max {report.max_residual_mm:.4f} mm",
        ]
    )


def format_report(report: FitReport) -> str:
    """A short human-readable table of the fit figures."""
    lines = [f"{'n':>3}  {'held-out RMS [mm]':>18}"]
    for n, v in sorted(report.heldout_rms_mm.items()):
        mark = "  <- chosen" if n == report.order else ""
        mark += "  (best)" if n == report.best_heldout_order else ""
        lines.append(f"{n:>3}  {v:>18.4f}{mark}")
    lines.append(f"samples: {report.n_samples}   chosen n: {report.order}")
    lines.append(
        f"fit residual (3-D tip distance): RMS {report.rms_residual_mm:.4f} mm, max {report.max_residual_mm:.4f} mm"
    )
    return "\n".join(lines)


def calibrate_main(data: str, out: str) -> int:
    """``workstation calibrate DATA.csv --out MODEL.json``: the one-curve model, or the
    direction-dependent one when the data have a ``direction`` column.

    Returns:
        0 on success; 2 on unusable input data or an unwritable output (one ``error: …`` line
        on stderr, no traceback).
    """
    model: SnakeModel | DirectionalSnakeModel
    try:
        chars = load_characterization(data)
        if chars.direction is not None:
            model, dreport = fit_directional(chars)
            text = format_directional_report(dreport)
        else:
            model, report = fit_data(chars)
            text = format_report(report)
    except CharacterizationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(text)
    try:
        model.save(out)
    except OSError as exc:
        print(f"error: cannot write model to {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
