"""The control step compiled with numba: ``Controller.build``'s QP and the post-solve check, fused.

The same equations, in the same order of operations, as the NumPy path (``RobotModel.linearize``,
each file of ``control.tasks`` and ``control.constraints``, ``QpProblem.scaled`` and the checks in
``Controller.step``); tests hold the two paths to the last bits. Two calls per solve:

- ``build``: FK + Jacobians + the closest shaft point (one pass), every row, box and task, and
  ``(P, c, G, h_l, h_u, x_l, x_u)`` in the solver's units, written in place into ``out``;
- ``accept``: the solution's largest row violation, ``q += Δq``, and on the last solve the true
  RCM distance and tip speed with the step shortened if needed.

``build`` and ``accept`` are compiled for their one signature when this module is imported
(contiguous float64 arrays; numba never compiles them again for other types) and cached in
``__pycache__`` (``cache=True``): a fresh checkout compiles once (~15 s), later imports load the
machine code (~0.5 s, plus ~0.5 s to import numba). Everything a compiled function calls lives in
this file, so numba's per-file cache check covers it all.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from workstation.core import FloatArray

# Layout of ``par`` (constants of one controller, SI units).
P_R = 0  # RCM point r (3)
P_N = 3  # entry axis n (3)
P_M = 6  # the polygon's reference direction m ⟂ n (3)
P_W = 9  # regularization weights (7)
P_QMIN = 16  # position limits (7 + 7)
P_QMAX = 23
P_QDMAX = 30  # speed limits (7)
P_SCAL = 37  # scalars from here:
S_LA, S_LB, S_QMAX_SNAKE, S_APOTHEM, S_RECOVER, S_PAIRED = range(P_SCAL, P_SCAL + 6)
S_SLO, S_SHI, S_COS_CONE, S_VTIP, S_SING, S_WC = range(P_SCAL + 6, P_SCAL + 12)
S_WP, S_QPREF, S_SMID, S_KPOST, S_VPOST, S_GUARD, S_SCALE = range(P_SCAL + 12, P_SCAL + 19)
S_VFRAC, S_SIDE, S_BACK = range(P_SCAL + 19, P_SCAL + 22)
# The tool's mount offset in the flange frame (3) and whether it has one (1: ``ToolGeometry.offset``).
S_OFF, S_HAS_OFF = P_SCAL + 22, P_SCAL + 25
# Then the counts of the arrays that follow ``par`` in ``cst``: polygon rows, snake weights, sines.
S_NROWS, S_NW, S_NSINES = range(P_SCAL + 26, P_SCAL + 29)
N_PAR = P_SCAL + 29


def pack(
    par: FloatArray, cs: FloatArray, dh: FloatArray, w: FloatArray, dw: FloatArray, sines: FloatArray
) -> FloatArray:
    """``cst``: ``par`` (``N_PAR``), then the polygon's ``(cos, sin)`` rows, the DH ``d`` and ``a``
    (12), the snake's Bernstein weights and their derivative's, and its ``(a, b, c)`` sines."""
    par = par.copy()
    par[S_NROWS], par[S_NW], par[S_NSINES] = cs.shape[0], w.shape[0], sines.shape[0]
    return np.concatenate((par, cs.ravel(), dh, w, dw, sines.ravel()))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _unpack(cst: FloatArray) -> tuple:
    """The views ``pack`` made: ``(par, cs, dh, w, dw, sines)``."""
    nr, nw, ns = int(cst[S_NROWS]), int(cst[S_NW]), int(cst[S_NSINES])
    i = N_PAR
    cs = cst[i : i + 2 * nr].reshape((nr, 2))
    i += 2 * nr
    dh = cst[i : i + 12]
    i += 12
    w = cst[i : i + nw]
    i += nw
    dw = cst[i : i + nw - 1]
    i += nw - 1
    sines = cst[i : i + 3 * ns].reshape((ns, 3))
    return cst[:N_PAR], cs, dh, w, dw, sines


#: Codes returned by ``build`` and ``finish``.
OK, BAD_INPUT, BAD_QP, VIOLATED, NO_SHORT_STEP = 0, 1, 2, 3, 4


def layout(k: int) -> dict[str, slice]:
    """Where each QP array sits in ``out`` (``k`` rows of G; matrices in Fortran order)."""
    sizes = (("P", 49), ("c", 7), ("G", 7 * k), ("h_l", k), ("h_u", k), ("x_l", 7), ("x_u", 7), ("tip", 3))
    out: dict[str, slice] = {}
    i = 0
    for name, size in sizes:
        out[name] = slice(i, i + size)
        i += size
    out["info"] = slice(i, i + 2)  # [bounds changed (0/1), a figure for the message]
    out["end"] = slice(i + 2, i + 2)
    return out


_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
_V = numba.types.float64[::1]  # a contiguous float64 vector
_RO = numba.types.Array(numba.types.float64, 1, "C", readonly=True)  # piqp's answer is read-only
_f8, _b1, _i8 = numba.types.float64, numba.types.boolean, numba.types.int64

#: ``scratch``: ``build`` uses [0, 195 + rows of the polygon ≤ 259), ``finish`` [_F0, SCRATCH).
_F0 = 260
SCRATCH = _F0 + 16

_SA = np.array((1.0, 0.0, 0.0, 1.0, -1.0, 0.0))
_CA = np.array((0.0, 1.0, 1.0, 0.0, 0.0, 1.0))


@_jit
def _fk(q: FloatArray, d_m: FloatArray, a_m: FloatArray, zs: FloatArray, os_: FloatArray, rp: FloatArray) -> None:
    """``ur5.fk_scalar`` into ``zs`` (18), ``os_`` (18) and ``rp`` (R row-major 9, then p 3)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    for i in range(6):
        zs[3 * i] = r02
        zs[3 * i + 1] = r12
        zs[3 * i + 2] = r22
        os_[3 * i] = px
        os_[3 * i + 1] = py
        os_[3 * i + 2] = pz
        th = q[i]
        ct = math.cos(th)
        st = math.sin(th)
        ca = _CA[i]
        sa = _SA[i]
        d = d_m[i]
        a = a_m[i]
        yx, yy, yz = -st * ca, ct * ca, sa
        zx, zy, zz = st * sa, -ct * sa, ca
        tx, ty, tz = a * ct, a * st, d
        px += r00 * tx + r01 * ty + r02 * tz
        py += r10 * tx + r11 * ty + r12 * tz
        pz += r20 * tx + r21 * ty + r22 * tz
        n00 = r00 * ct + r01 * st
        n10 = r10 * ct + r11 * st
        n20 = r20 * ct + r21 * st
        n01 = r00 * yx + r01 * yy + r02 * yz
        n11 = r10 * yx + r11 * yy + r12 * yz
        n21 = r20 * yx + r21 * yy + r22 * yz
        n02 = r00 * zx + r01 * zy + r02 * zz
        n12 = r10 * zx + r11 * zy + r12 * zz
        n22 = r20 * zx + r21 * zy + r22 * zz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
    rp[0], rp[1], rp[2], rp[3], rp[4], rp[5], rp[6], rp[7], rp[8] = r00, r01, r02, r10, r11, r12, r20, r21, r22
    rp[9], rp[10], rp[11] = px, py, pz


@_jit
def _tool_origin(rp: FloatArray, par: FloatArray) -> None:
    """``RobotModel._origin``: the flange position ``rp[9:12]`` moved by ``R · offset`` in place (a tool
    with a mount offset only; the same operations as the NumPy path)."""
    if par[S_HAS_OFF] == 0.0:
        return
    ox, oy, oz = par[S_OFF], par[S_OFF + 1], par[S_OFF + 2]
    rp[9] = rp[9] + (rp[0] * ox + rp[1] * oy + rp[2] * oz)
    rp[10] = rp[10] + (rp[3] * ox + rp[4] * oy + rp[5] * oz)
    rp[11] = rp[11] + (rp[6] * ox + rp[7] * oy + rp[8] * oz)


@_jit
def _snake_tip(q_sdm: float, q_max: float, w: FloatArray, dw: FloatArray, sines: FloatArray) -> tuple:
    """``SnakeModel.tip``: ``(p_x, p_z, dp_x/dq, dp_z/dq)`` [m, m/m]."""
    t = 1.0 - q_sdm / q_max
    s = 1.0 - t
    n = w.shape[0] - 1
    px = 0.0
    tk = 1.0
    for k in range(n + 1):
        px += w[k] * tk * s ** float(n - k)
        tk *= t
    dpx_dt = 0.0
    tk = 1.0
    for k in range(n):
        dpx_dt += dw[k] * tk * s ** float(n - 1 - k)
        tk *= t
    dpx = -dpx_dt / q_max
    pz = 0.0
    dpz_dpx = 0.0
    for i in range(sines.shape[0]):
        a, b, c = sines[i, 0], sines[i, 1], sines[i, 2]
        arg = b * px + c
        pz += a * math.sin(arg)
        dpz_dpx += a * b * math.cos(arg)
    return px, pz, dpx, dpz_dpx * dpx


@_jit
def _rcm_distance_and_tip(
    q: FloatArray,
    par: FloatArray,
    dh: FloatArray,
    w: FloatArray,
    dw: FloatArray,
    sines: FloatArray,
    scratch: FloatArray,
    tip: FloatArray,
) -> float:
    """``RobotModel.rcm_distance_and_tip``: the distance [m] returned, the model tip into ``tip``."""
    zs, os_, rp = scratch[0:18], scratch[18:36], scratch[36:48]
    _fk(q, dh[0:6], dh[6:12], zs, os_, rp)
    _tool_origin(rp, par)
    ax, ay, az = rp[2], rp[5], rp[8]
    wx, wy, wz = par[P_R] - rp[9], par[P_R + 1] - rp[10], par[P_R + 2] - rp[11]
    s = wx * ax + wy * ay + wz * az
    ux, uy, uz = wx - s * ax, wy - s * ay, wz - s * az
    lb = par[S_LB]
    sx, sz, _, _ = _snake_tip(q[6], par[S_QMAX_SNAKE], w, dw, sines)
    tip[0] = rp[9] + lb * ax + rp[0] * sx + ax * sz
    tip[1] = rp[10] + lb * ay + rp[3] * sx + ay * sz
    tip[2] = rp[11] + lb * az + rp[6] * sx + az * sz
    return math.sqrt(ux * ux + uy * uy + uz * uz)


@numba.njit([_i8(_V, _V, _V, _b1, _V, _f8, _V, _V, _V)], cache=True, nogil=True, error_model="numpy")
def build(
    q: FloatArray,
    q_start: FloatArray,
    tip_start: FloatArray,
    first: bool,
    target: FloatArray,
    dt: float,
    cst: FloatArray,
    scratch: FloatArray,
    out: FloatArray,
) -> int:
    """The QP at ``q`` into ``out`` (``layout``); ``first``: the period's first linearization, ``q``
    is set to ``q_start`` and its tip written to ``tip_start``. Returns ``OK``, ``BAD_INPUT`` (q or
    target not finite) or ``BAD_QP`` (a non-finite Jacobian or row)."""
    par, cs, dh, w, dw, sines = _unpack(cst)
    if first:
        for i in range(7):
            q[i] = q_start[i]
    acc = 0.0
    for i in range(7):
        acc += q[i] * q[i]
    for i in range(3):
        acc += target[i] * target[i]
    if not math.isfinite(acc):
        return BAD_INPUT
    k = cs.shape[0] + 5
    iP, ic, iG = 0, 49, 56
    ihl = iG + 7 * k
    ihu = ihl + k
    ixl = ihu + k
    ixu = ixl + 7
    itip = ixu + 7
    iinfo = itip + 3
    # -- coupled kinematics at q (RobotModel.linearize) ------------------------------------
    zs, os_, rp = scratch[0:18], scratch[18:36], scratch[36:48]
    _fk(q, dh[0:6], dh[6:12], zs, os_, rp)
    _tool_origin(rp, par)
    r00, r02, r10, r12, r20, r22 = rp[0], rp[2], rp[3], rp[5], rp[6], rp[8]
    fx, fy, fz = rp[9], rp[10], rp[11]
    ax, ay, az = r02, r12, r22
    la = par[S_LA]
    lb = par[S_LB]
    psx, psy, psz = fx + la * ax, fy + la * ay, fz + la * az
    pbx, pby, pbz = fx + lb * ax, fy + lb * ay, fz + lb * az
    sx, sz, dsx, dsz = _snake_tip(q[6], par[S_QMAX_SNAKE], w, dw, sines)
    tx, ty, tz = pbx + r00 * sx + r02 * sz, pby + r10 * sx + r12 * sz, pbz + r20 * sx + r22 * sz
    rx, ry, rz = par[P_R], par[P_R + 1], par[P_R + 2]
    wx, wy, wz = rx - psx, ry - psy, rz - psz
    s = wx * ax + wy * ay + wz * az
    cx, cy, cz = psx + s * ax, psy + s * ay, psz + s * az
    J = scratch[48:69].reshape((3, 7))  # J_tip
    Jcu = scratch[69:93].reshape((3, 8))  # [J_c | u]
    ds = scratch[93:100]  # ∂s/∂q
    da = scratch[100:121].reshape((3, 7))  # ∂a/∂q
    for i in range(6):
        kk = 3 * i
        zx, zy, zz = zs[kk], zs[kk + 1], zs[kk + 2]
        ox, oy, oz = os_[kk], os_[kk + 1], os_[kk + 2]
        dx, dy, dz = tx - ox, ty - oy, tz - oz
        J[0, i], J[1, i], J[2, i] = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx
        ex, ey, ez = psx - ox, psy - oy, psz - oz
        jx, jy, jz = zy * ez - zz * ey, zz * ex - zx * ez, zx * ey - zy * ex
        vx, vy, vz = zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax
        d_i = -(jx * ax + jy * ay + jz * az) + (vx * wx + vy * wy + vz * wz)
        ds[i] = d_i
        Jcu[0, i], Jcu[1, i], Jcu[2, i] = jx + s * vx + ax * d_i, jy + s * vy + ay * d_i, jz + s * vz + az * d_i
        da[0, i], da[1, i], da[2, i] = vx, vy, vz
    J[0, 6], J[1, 6], J[2, 6] = r00 * dsx + r02 * dsz, r10 * dsx + r12 * dsz, r20 * dsx + r22 * dsz
    Jcu[0, 6] = Jcu[1, 6] = Jcu[2, 6] = 0.0
    ds[6] = 0.0
    da[0, 6] = da[1, 6] = da[2, 6] = 0.0
    Jcu[0, 7], Jcu[1, 7], Jcu[2, 7] = rx - cx, ry - cy, rz - cz
    ux, uy, uz = rx - cx, ry - cy, rz - cz
    out[itip], out[itip + 1], out[itip + 2] = tx, ty, tz
    if first:
        tip_start[0], tip_start[1], tip_start[2] = tx, ty, tz
    # -- E = perpendicular_basis(a, m) -------------------------------------------------------
    mx, my, mz = par[P_M], par[P_M + 1], par[P_M + 2]
    dd = mx * ax + my * ay + mz * az
    x, y, z = mx - dd * ax, my - dd * ay, mz - dd * az
    inv = 1.0 / math.sqrt(x * x + y * y + z * z)
    x, y, z = x * inv, y * inv, z * inv
    E = scratch[121:127].reshape((2, 3))
    E[0, 0], E[0, 1], E[0, 2] = x, y, z
    E[1, 0], E[1, 1], E[1, 2] = ay * z - az * y, az * x - ax * z, ax * y - ay * x
    SC = par[S_SCALE]
    G = out[iG : iG + 7 * k]  # Fortran order: G[row, col] at row + k * col
    hl = out[ihl : ihl + k]
    hu = out[ihu : ihu + k]
    # -- RCM polygon (constraints.rcm) -------------------------------------------------------
    nr = cs.shape[0]
    paired = par[S_PAIRED] != 0.0
    apothem = par[S_APOTHEM]
    vu = scratch[127 : 127 + nr]
    for r in range(nr):
        v0 = cs[r, 0] * E[0, 0] + cs[r, 1] * E[1, 0]
        v1 = cs[r, 0] * E[0, 1] + cs[r, 1] * E[1, 1]
        v2 = cs[r, 0] * E[0, 2] + cs[r, 1] * E[1, 2]
        for col in range(7):
            G[r + k * col] = v0 * Jcu[0, col] + v1 * Jcu[1, col] + v2 * Jcu[2, col]
        vu[r] = v0 * Jcu[0, 7] + v1 * Jcu[1, 7] + v2 * Jcu[2, 7]
    if ux * ux + uy * uy + uz * uz <= apothem * apothem:
        a_rcm = apothem
    else:
        reach = -np.inf
        for r in range(nr):
            reach = max(reach, abs(vu[r]) if paired else -vu[r])
        a_rcm = max(apothem, reach - par[S_RECOVER])
    for r in range(nr):
        hu[r] = (a_rcm + vu[r]) * SC
        hl[r] = (-a_rcm + vu[r]) * SC if paired else -np.inf
    # -- shaft range (constraints.shaft_range) ---------------------------------------------
    r = nr
    for col in range(7):
        G[r + k * col] = ds[col]
    hl[r] = min(par[S_SLO] - s, par[S_BACK]) * SC
    hu[r] = max(par[S_SHI] - s, -par[S_BACK]) * SC
    # -- entry cone (constraints.entry_cone) -------------------------------------------------
    r = nr + 1
    nx, ny, nz = par[P_N], par[P_N + 1], par[P_N + 2]
    for col in range(7):
        G[r + k * col] = nx * da[0, col] + ny * da[1, col] + nz * da[2, col]
    hl[r] = min(par[S_COS_CONE] - (nx * ax + ny * ay + nz * az), 0.0) * SC
    hu[r] = np.inf
    # -- tip speed (constraints.tip_speed) ---------------------------------------------------
    v_dt = par[S_VFRAC] * par[S_VTIP] * dt
    U = scratch[127 + nr : 136 + nr].reshape((3, 3))
    bw = scratch[136 + nr : 139 + nr]
    p0x, p0y, p0z = tip_start[0], tip_start[1], tip_start[2]
    ddx, ddy, ddz = target[0] - p0x, target[1] - p0y, target[2] - p0z
    norm = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
    if norm > 1e-12:
        dx, dy, dz = ddx / norm, ddy / norm, ddz / norm
        aax, aay, aaz = abs(dx), abs(dy), abs(dz)
        if aax <= aay and aax <= aaz:
            ex, ey, ez = 1.0 - dx * dx, -dx * dy, -dx * dz
        elif aay <= aaz:
            ex, ey, ez = -dy * dx, 1.0 - dy * dy, -dy * dz
        else:
            ex, ey, ez = -dz * dx, -dz * dy, 1.0 - dz * dz
        inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
        ex, ey, ez = ex * inv, ey * inv, ez * inv
        U[0, 0], U[0, 1], U[0, 2] = dx, dy, dz
        U[1, 0], U[1, 1], U[1, 2] = ex, ey, ez
        U[2, 0], U[2, 1], U[2, 2] = dy * ez - dz * ey, dz * ex - dx * ez, dx * ey - dy * ex
        bw[0], bw[1], bw[2] = v_dt, par[S_SIDE] * v_dt, par[S_SIDE] * v_dt
    else:
        cc = v_dt / math.sqrt(3.0)
        for i in range(3):
            for j in range(3):
                U[i, j] = 1.0 if i == j else 0.0
            bw[i] = cc
    for i in range(3):
        r = nr + 2 + i
        for col in range(7):
            G[r + k * col] = U[i, 0] * J[0, col] + U[i, 1] * J[1, col] + U[i, 2] * J[2, col]
        if first:
            hl[r] = -bw[i] * SC
            hu[r] = bw[i] * SC
        else:
            mv = U[i, 0] * (tx - p0x) + U[i, 1] * (ty - p0y) + U[i, 2] * (tz - p0z)
            hl[r] = min(-bw[i] - mv, 0.0) * SC
            hu[r] = max(bw[i] - mv, 0.0) * SC
    # -- boxes: position limits, speed limits, singularity margins --------------------------
    changed = 0.0
    for j in range(7):
        lo = min(par[P_QMIN + j] - q[j], 0.0)
        hi = max(par[P_QMAX + j] - q[j], 0.0)
        used = q[j] - q_start[j]
        b = par[P_QDMAX + j] * dt
        lo = max(lo, -b - used)
        hi = min(hi, b - used)
        if j == 2:
            if q[2] < 0:
                hi = min(hi, max(-par[S_SING] - q[2], 0.0))
            else:
                lo = max(lo, min(par[S_SING] - q[2], 0.0))
        elif j == 4:
            kq = math.floor(q[4] / math.pi)
            lo = max(lo, min(kq * math.pi + par[S_SING] - q[4], 0.0))
            hi = min(hi, max((kq + 1) * math.pi - par[S_SING] - q[4], 0.0))
        lo *= SC
        hi *= SC
        if out[ixl + j] != lo or out[ixu + j] != hi:
            changed = 1.0
        out[ixl + j] = lo
        out[ixu + j] = hi
    out[iinfo] = changed
    # -- tasks: tip, RCM centering, posture (control.tasks), stacked; then P = AᵀA + W², c ---
    A = scratch[139 + nr : 188 + nr].reshape((7, 7))
    bvec = scratch[188 + nr : 195 + nr]
    for col in range(7):
        A[0, col], A[1, col], A[2, col] = J[0, col], J[1, col], J[2, col]
    bvec[0], bvec[1], bvec[2] = target[0] - tx, target[1] - ty, target[2] - tz
    wc = par[S_WC]
    for i in range(2):
        for col in range(8):
            val = wc * (E[i, 0] * Jcu[0, col] + E[i, 1] * Jcu[1, col] + E[i, 2] * Jcu[2, col])
            if col < 7:
                A[3 + i, col] = val
            else:
                bvec[3 + i] = val
    wp = par[S_WP]
    k_dt = par[S_KPOST] * dt
    vpost = par[S_VPOST] * dt
    d_cable = min(max(k_dt * (par[S_QPREF] - q[6]), -vpost), vpost)
    d_shaft = min(max(k_dt * (par[S_SMID] - s), -vpost), vpost)
    for col in range(7):
        A[5, col] = wp if col == 6 else 0.0
        A[6, col] = wp * ds[col]
    bvec[5] = wp * d_cable
    bvec[6] = wp * d_shaft
    finite = 0.0
    for i in range(7):
        for j in range(7):
            acc = 0.0
            for rr in range(7):
                acc += A[rr, i] * A[rr, j]
            if i == j:
                acc += par[P_W + i] * par[P_W + i]
            out[iP + i + 7 * j] = acc
        acc = 0.0
        for rr in range(7):
            acc += (-SC * bvec[rr]) * A[rr, i]
        out[ic + i] = acc
        finite += acc
    for i in range(7 * k):
        finite += G[i]
    if not math.isfinite(finite):
        return BAD_QP
    return OK


@_jit
def _violation(x: FloatArray, k: int, scale: float, out: FloatArray) -> float:
    """``QpProblem.max_violation`` of ``Δq = x / scale`` against the rows and boxes in ``out`` [SI]."""
    iG = 56
    ihl = iG + 7 * k
    ihu = ihl + k
    ixl = ihu + k
    ixu = ixl + 7
    m = -np.inf
    for r in range(k):
        g = 0.0
        for col in range(7):
            g += out[iG + r + k * col] * (x[col] / scale)
        m = max(m, out[ihl + r] / scale - g, g - out[ihu + r] / scale)
    for j in range(7):
        dq = x[j] / scale
        m = max(m, out[ixl + j] / scale - dq, dq - out[ixu + j] / scale)
    if m != m:
        return m
    return m if m > 0.0 else 0.0


@numba.njit(
    [_i8(x, _V, _V, _V, _b1, _f8, _f8, _V, _V, _V, _V) for x in (_RO, _V)], cache=True, nogil=True, error_model="numpy"
)
def accept(
    x: FloatArray,
    qk: FloatArray,
    q0: FloatArray,
    tip_start: FloatArray,
    last: bool,
    dt: float,
    tol: float,
    cst: FloatArray,
    scratch: FloatArray,
    out: FloatArray,
    result: FloatArray,
) -> int:
    """piqp's answer ``x`` [mm, mrad]: rejected (``VIOLATED``, the violation [SI] in ``out``'s info)
    if it violates a row or box by more than ``tol``, else ``qk += x / scale``; on the ``last``
    solve of the period, the true-kinematics check of ``Controller.step`` on ``qk`` (shortened in
    place if needed; ``NO_SHORT_STEP`` with the RCM distance [m] in the info if no step is short
    enough), and then ``result`` = ``[q_next (7), q_next − q0 (7), the model tip there (3)]``.
    Returns ``OK`` or the reason."""
    par, cs, dh, w, dw, sines = _unpack(cst)
    k = cs.shape[0] + 5
    scale = par[S_SCALE]
    info = out.shape[0] - 2
    viol = _violation(x, k, scale, out)
    if not (viol <= tol):
        out[info + 1] = viol
        return VIOLATED
    for j in range(7):
        qk[j] += x[j] / scale
    if not last:
        return OK
    tip = scratch[_F0 : _F0 + 3]
    guard = par[S_GUARD]
    d = _rcm_distance_and_tip(qk, par, dh, w, dw, sines, scratch, tip)
    v_dt = par[S_VTIP] * dt
    ex, ey, ez = tip[0] - tip_start[0], tip[1] - tip_start[1], tip[2] - tip_start[2]
    moved = math.sqrt(ex * ex + ey * ey + ez * ez)
    if d > guard or moved > v_dt:
        d0 = _rcm_distance_and_tip(q0, par, dh, w, dw, sines, scratch, scratch[_F0 + 3 : _F0 + 6])
        step = scratch[_F0 + 6 : _F0 + 13]
        for j in range(7):
            step[j] = qk[j] - q0[j]
        alpha = 1.0
        while (d > guard and d > d0) or moved > v_dt:
            alpha *= 0.5
            if alpha < 0.1:
                out[info + 1] = d
                return NO_SHORT_STEP
            for j in range(7):
                qk[j] = q0[j] + alpha * step[j]
            d = _rcm_distance_and_tip(qk, par, dh, w, dw, sines, scratch, tip)
            ex, ey, ez = tip[0] - tip_start[0], tip[1] - tip_start[1], tip[2] - tip_start[2]
            moved = math.sqrt(ex * ex + ey * ey + ez * ez)
    for j in range(7):
        result[j] = qk[j]
        result[7 + j] = qk[j] - q0[j]
    result[14], result[15], result[16] = tip[0], tip[1], tip[2]
    return OK


def warm_up() -> None:
    """Run both kernels once on throwaway data (what a first control step would otherwise pay)."""
    k = 13
    par = np.zeros(N_PAR)
    par[S_QMAX_SNAKE] = par[S_SCALE] = 1.0
    par[P_M] = 1.0
    par[P_N + 2] = 1.0
    cst = pack(par, np.zeros((k - 5, 2)), np.zeros(12), np.ones(3), np.ones(2), np.zeros((1, 3)))
    scratch = np.zeros(SCRATCH)
    out = np.zeros(layout(k)["end"].start)
    q = np.zeros(7)
    tip = np.zeros(3)
    build(q, q, tip, True, np.ones(3), 0.01, cst, scratch, out)
    x = np.zeros(7)
    x.flags.writeable = False
    accept(x, q.copy(), q, tip, True, 0.01, 1e-7, cst, scratch, out, np.zeros(17))
