"""The snake's backbone as the controller models it: the circular arc through the fitted tip.

The fitted model (``snake.py``) gives the tip ``(x, z)`` in the snake base frame only. Its backbone
is taken as the arc leaving the base along z and ending at that tip: with the half bend
``h = atan2(x, z)``, the bend ``φ = 2h``, the chord ``ρ = |(x, z)|`` and the arc length
``ℓ = ρ / B(h)``, the point at the fraction ``f ∈ [0, 1]`` of the arc and its tangent are

    p(f) = ℓ f (A(fφ), 0, B(fφ)),   t(f) = (sin fφ, 0, cos fφ),
    A(θ) = (1 − cos θ) / θ,   B(θ) = sin θ / θ          (p(1) = the fitted tip).

In the world: ``c(f) = p_snakebase + R_world_flange p(f)``. The tool's centre line is the straight
shaft, then this arc; ``tool_closest`` finds its point closest to the RCM point ``r`` and the
Jacobians the RCM rows need when that point lies on the flexible part (docs/fixtures.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics.coupled import ClosestPoint, CoupledState, RobotModel
from workstation.kinematics.snake import SnakeModel

_SMALL = 1e-2  # below this |θ| the series (error ~θ⁶) replace the quotients


def _ab(th: float) -> tuple[float, float, float, float]:
    """``A(θ), B(θ), A'(θ), B'(θ)`` (module docstring), by series near 0."""
    if abs(th) < _SMALL:
        t2 = th * th
        return (
            th * (0.5 - t2 / 24.0 + t2 * t2 / 720.0),
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            0.5 - t2 / 8.0 + t2 * t2 / 144.0,
            th * (-1.0 / 3.0 + t2 / 30.0),
        )
    s, c = math.sin(th), math.cos(th)
    return (1.0 - c) / th, s / th, (th * s - (1.0 - c)) / (th * th), (th * c - s) / (th * th)


class Arc(NamedTuple):
    """The modelled backbone at one cable value: ``ℓ`` [m], ``φ`` [rad] and their cable derivatives."""

    length_m: float
    bend_rad: float
    dlength: float
    dbend: float


def backbone_arc(snake: SnakeModel, q_sdm_m: float) -> Arc:
    """``(ℓ, φ, dℓ/dq, dφ/dq)`` from the fitted tip and its derivative (module docstring)."""
    x, z, dx, dz = snake.tip(q_sdm_m)
    rho2 = x * x + z * z
    rho = math.sqrt(rho2)
    h = math.atan2(x, z)
    dh = (z * dx - x * dz) / rho2
    drho = (x * dx + z * dz) / rho
    _, b, _, db = _ab(h)
    ell = rho / b
    return Arc(ell, 2.0 * h, drho / b - rho * db * dh / (b * b), 2.0 * dh)


def arc_point(g: Arc, f: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """In the snake base frame at fraction ``f``: ``(p, ∂p/∂q_sdm, t, ∂p_f/∂q_sdm)``, shape (3,) each;
    ``p_f = ∂p/∂f = ℓ t``."""
    ell, phi, dl, dphi = g
    th = f * phi
    a, b, da, db = _ab(th)
    s, c = math.sin(th), math.cos(th)
    p = np.array((ell * f * a, 0.0, ell * f * b))
    dp = np.array((dl * f * a + ell * f * f * dphi * da, 0.0, dl * f * b + ell * f * f * dphi * db))
    t = np.array((s, 0.0, c))
    dpf = np.array((dl * s + ell * f * dphi * c, 0.0, dl * c - ell * f * dphi * s))
    return p, dp, t, dpf


class BodyPoints(NamedTuple):
    """Points on the modelled backbone (world frame): positions [m] (K, 3) and Jacobians (K, 3, 7)."""

    p_m: FloatArray
    J: FloatArray


def body_points(model: RobotModel, st: CoupledState, fractions: FloatArray) -> BodyPoints:
    """The backbone at ``fractions`` of the arc for the state ``st`` (``model.evaluate``), with
    ``∂c/∂θ_i = z_i × (c − o_i)`` and ``∂c/∂q_sdm = R ∂p/∂q_sdm`` at fixed fractions."""
    g = backbone_arc(model.snake, float(st.q[6]))
    R = st.arm.R
    P = np.empty((len(fractions), 3))
    J = np.empty((len(fractions), 3, 7))
    for k, f in enumerate(fractions):
        p, dp, _, _ = arc_point(g, float(f))
        c = st.p_snakebase + R @ p
        P[k] = c
        J[k, :, :6] = st.arm.point_jacobian(c)
        J[k, :, 6] = R @ dp
    return BodyPoints(P, J)


class ToolClosest(NamedTuple):
    """The point of the tool's centre line (shaft, then the modelled arc) closest to the RCM point.

    Attributes:
        closest: as ``coupled.ClosestPoint``: ``s`` the arc length from the shaft start (beyond
            ``L_shaft`` on the flexible part), ``J_c`` and ``ds_dq`` the total derivatives (the
            point slides along the tool), ``da_dq`` the straight shaft axis' rate.
        tangent: unit tangent of the centre line there (the shaft axis on the shaft). Shape (3,).
        fraction: fraction of the arc (0 while on the shaft).
    """

    closest: ClosestPoint
    tangent: FloatArray
    fraction: float


def _arc_foot(st: CoupledState, r: FloatArray, g: Arc, f0: float) -> float:
    """The fraction ``f`` where ``g(f) = (c(f) − r) · c_f(f) = 0``, by Newton from ``f0`` in [0, 1]."""
    R = st.arm.R
    w = st.p_snakebase - r
    f = f0
    for _ in range(20):
        p, _, t, _ = arc_point(g, f)
        d = w + R @ p
        cf = g.length_m * (R @ t)
        th = f * g.bend_rad
        cff = g.length_m * g.bend_rad * (R @ np.array((math.cos(th), 0.0, -math.sin(th))))
        gv = float(d @ cf)
        gf = float(cf @ cf + d @ cff)
        step = gv / gf if gf > 0 else 0.0
        f_new = min(max(f - step, 0.0), 1.0)
        if abs(f_new - f) < 1e-13:
            return f_new
        f = f_new
    return f


def tool_closest(model: RobotModel, st: CoupledState, r_world: FloatArray) -> ToolClosest:
    """Closest point of the tool's centre line to ``r_world`` and its Jacobians (module docstring).

    On the straight shaft (the line's closest point ``s ≤ L_shaft``) it is ``RobotModel.closest_point``.
    On the arc at fraction ``f`` (``g(f, q) = 0``): ``∂f/∂q = −(∂g/∂q) / (∂g/∂f)`` with
    ``∂g/∂f = c_f·c_f + (c − r)·c_ff``, ``∂g/∂θ_i = (z_i × (c − o_i))·c_f + (c − r)·(z_i × c_f)``,
    ``∂g/∂q_sdm = (R ∂p/∂q)·c_f + (c − r)·(R ∂p_f/∂q)``; ``J_c = ∂c/∂q|_f + c_f ⊗ ∂f/∂q`` and
    ``s = L_shaft + f ℓ``, ``∂s/∂q = ℓ ∂f/∂q + f ∂ℓ/∂q``.
    """
    r = np.asarray(r_world, dtype=float)
    a = st.axis
    L = model.tool.shaft_len_m
    s_line = float((r - st.p_shaft_start) @ a)
    if s_line <= L:
        return ToolClosest(RobotModel.closest_point(st, r), a, 0.0)
    g = backbone_arc(model.snake, float(st.q[6]))
    f = _arc_foot(st, r, g, min((s_line - L) / g.length_m, 1.0))
    R = st.arm.R
    arm = st.arm
    p, dp, t, dpf = arc_point(g, f)
    c = st.p_snakebase + R @ p
    cf = g.length_m * (R @ t)
    th = f * g.bend_rad
    cff = g.length_m * g.bend_rad * (R @ np.array((math.cos(th), 0.0, -math.sin(th))))
    d = c - r
    J_fixed = np.empty((3, 7))
    J_fixed[:, :6] = arm.point_jacobian(c)
    J_fixed[:, 6] = R @ dp
    zcf = np.cross(arm.z, cf)  # z_i × c_f, (6, 3)
    dg = np.empty(7)
    dg[:6] = cf @ J_fixed[:, :6] + zcf @ d
    dg[6] = float(J_fixed[:, 6] @ cf + d @ (R @ dpf))
    gf = float(cf @ cf + d @ cff)
    df = -dg / gf
    J_c = J_fixed + np.outer(cf, df)
    ds = g.length_m * df
    ds[6] += f * g.dlength
    da = np.zeros((3, 7))
    da[:, :6] = np.cross(arm.z, a).T
    cp = ClosestPoint(c=c, s=L + f * g.length_m, u=r - c, J_c=J_c, ds_dq=ds, da_dq=da)
    return ToolClosest(cp, R @ t, f)


def tool_distance(model: RobotModel, q: FloatArray, r_world: FloatArray) -> float:
    """Distance of ``r_world`` from the tool's centre line at ``q`` [m] (no Jacobians)."""
    st = model.evaluate(np.asarray(q, dtype=float))
    r = np.asarray(r_world, dtype=float)
    s_line = float((r - st.p_shaft_start) @ st.axis)
    L = model.tool.shaft_len_m
    if s_line <= L:
        return model.rcm_distance(st.q, r)
    g = backbone_arc(model.snake, float(st.q[6]))
    f = _arc_foot(st, r, g, min((s_line - L) / g.length_m, 1.0))
    p, _, _, _ = arc_point(g, f)
    return float(np.linalg.norm(st.p_snakebase + st.arm.R @ p - r))
