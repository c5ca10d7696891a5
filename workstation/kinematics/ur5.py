"""UR5 kinematics from its standard Denavit-Hartenberg parameters.

Frames (see ``docs/conventions.md``): ``world`` is the UR5 base frame of the DH model (z up,
the frame the UR controller calls ``base``); frame ``i`` (1..6) is the DH frame attached to
link ``i``; frame 6 is the tool flange (``tool0`` in the URDF). Standard DH, one link:

    T_{i-1,i} = Rot_z(theta_i) · Trans_z(d_i) · Trans_x(a_i) · Rot_x(alpha_i)

so joint ``i`` rotates about the z axis of frame ``i-1``. The geometric Jacobian of a point
``p`` fixed to link 6 has columns ``[z_{i-1} × (p − o_{i-1}); z_{i-1}]`` (brief §3, report
eq. 2). Everything is in SI units: metres and radians.

The hot path (``axes_and_flange``) uses scalar ``math`` instead of small numpy products: on
this machine that is ~4× faster for a 6-link chain (architecture doc, performance budget).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from workstation.core import FloatArray

#: UR5 DH parameters (UR's published values; report table 1 rounds them).
D_M = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
A_M = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
ALPHA_RAD = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
# Exact sines and cosines of alpha (avoid the 6e-17 of cos(pi/2)).
_SA = (1.0, 0.0, 0.0, 1.0, -1.0, 0.0)
_CA = (0.0, 1.0, 1.0, 0.0, 0.0, 1.0)

#: Joint position limits [rad]. The controller's UR5 allows ±2π on every joint; the elbow is
#: limited to ±π as in the URDF (self-collision of the forearm with the upper arm).
Q_MIN_RAD = np.array([-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi])
Q_MAX_RAD = -Q_MIN_RAD
#: Hardware joint speed limits [rad/s] (UR5 data sheet: 180 °/s on every joint).
QD_MAX_RAD_S = np.full(6, math.pi)

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


def dh_transform(theta: float, d: float, a: float, alpha: float) -> FloatArray:
    """One standard DH link transform ``T_{i-1,i}``. Shape (4, 4)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def fk_all(q: FloatArray) -> FloatArray:
    """Poses of every DH frame in the world: ``Ts_world_frame[i] = T_world_i`` for i = 0..6.

    Args:
        q: joint angles [rad]. Shape (6,).
    Returns:
        Shape (7, 4, 4); index 0 is the identity (world = frame 0), index 6 the flange.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"q must have shape (6,), got {q.shape}")
    out = np.empty((7, 4, 4))
    out[0] = np.eye(4)
    for i in range(6):
        out[i + 1] = out[i] @ dh_transform(q[i], D_M[i], A_M[i], ALPHA_RAD[i])
    return out


def fk_flange(q: FloatArray) -> FloatArray:
    """``T_world_flange`` (DH frame 6). Shape (4, 4)."""
    return fk_all(q)[6]


class ArmKinematics(NamedTuple):
    """What the controller needs of the arm at one configuration.

    Attributes:
        z: joint axes in the world, ``z[i]`` = z axis of frame i (axis of joint i+1). Shape (6, 3).
        o: points on those axes, ``o[i]`` = origin of frame i [m]. Shape (6, 3).
        R: ``R_world_flange``. Shape (3, 3).
        p: flange origin in the world [m]. Shape (3,).
    """

    z: FloatArray
    o: FloatArray
    R: FloatArray
    p: FloatArray

    def point_jacobian(self, p_world: FloatArray) -> FloatArray:
        """Linear-velocity Jacobian of a point fixed to link 6: ``J[:, i] = z_i × (p − o_i)``.

        Args:
            p_world: the point's current position in the world [m]. Shape (3,).
        Returns:
            Shape (3, 6) [m/rad].
        """
        d = p_world - self.o
        z = self.z
        # z × d written out: np.cross is slow on 3-vectors.
        return np.array(
            [
                z[:, 1] * d[:, 2] - z[:, 2] * d[:, 1],
                z[:, 2] * d[:, 0] - z[:, 0] * d[:, 2],
                z[:, 0] * d[:, 1] - z[:, 1] * d[:, 0],
            ]
        )

    def geometric_jacobian(self, p_world: FloatArray) -> FloatArray:
        """6×6 geometric Jacobian ``[J_v; J_ω]`` of a point fixed to link 6. Shape (6, 6)."""
        return np.vstack([self.point_jacobian(p_world), self.z.T])


def flange_poses(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(R_world_flange, p_world_flange)`` of many configurations at once (the chain of ``fk_scalar``,
    vectorized over the first axis).

    Args:
        q: joint angles [rad]. Shape (N, 6).
    Returns:
        Shapes (N, 3, 3) and (N, 3) [m].
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] < 6:
        raise ValueError(f"q must have shape (N, 6), got {q.shape}")
    N = q.shape[0]
    R = np.broadcast_to(np.eye(3), (N, 3, 3)).copy()
    p = np.zeros((N, 3))
    for i in range(6):
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa, d, a = _CA[i], _SA[i], D_M[i], A_M[i]
        # The link's rotation columns x = (ct, st, 0), y = (−st ca, ct ca, sa), z = (st sa, −ct sa, ca)
        # and its translation (a ct, a st, d), all in frame i.
        t = np.stack((a * ct, a * st, np.full(N, d)), axis=1)
        p = p + np.einsum("nij,nj->ni", R, t)
        L = np.empty((N, 3, 3))
        L[:, 0, 0], L[:, 1, 0], L[:, 2, 0] = ct, st, 0.0
        L[:, 0, 1], L[:, 1, 1], L[:, 2, 1] = -st * ca, ct * ca, sa
        L[:, 0, 2], L[:, 1, 2], L[:, 2, 2] = st * sa, -ct * sa, ca
        R = R @ L
    return R, p


def axes_and_flange(q: FloatArray) -> ArmKinematics:
    """Forward kinematics in the form the Jacobians need (scalar fast path).

    Args:
        q: joint angles [rad]. Shape (6,).
    """
    zs, os_, R, p = fk_scalar(q)
    return ArmKinematics(
        z=np.array(zs).reshape(6, 3),
        o=np.array(os_).reshape(6, 3),
        R=np.array(R).reshape(3, 3),
        p=np.array(p),
    )


def fk_scalar(q: FloatArray) -> tuple[list[float], list[float], tuple[float, ...], tuple[float, float, float]]:
    """The FK chain in plain floats: ``(z, o, R, p)``.

    ``z`` and ``o`` are flat lists of 18 floats (joint axis i and a point on it at [3i:3i+3]),
    ``R`` = ``R_world_flange`` row-major (9 floats), ``p`` the flange origin [m].
    """
    # R = R_world_{i}, p = o_i, accumulated link by link in plain floats.
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    zs = [0.0] * 18
    os_ = [0.0] * 18
    for i in range(6):
        zs[3 * i] = r02
        zs[3 * i + 1] = r12
        zs[3 * i + 2] = r22
        os_[3 * i] = px
        os_[3 * i + 1] = py
        os_[3 * i + 2] = pz
        th = float(q[i])
        ct = math.cos(th)
        st = math.sin(th)
        ca = _CA[i]
        sa = _SA[i]
        d = D_M[i]
        a = A_M[i]
        # Link rotation columns: x = (ct, st, 0), y = (-st ca, ct ca, sa), z = (st sa, -ct sa, ca)
        yx, yy, yz = -st * ca, ct * ca, sa
        zx, zy, zz = st * sa, -ct * sa, ca
        # Translation of the link in frame i: (a ct, a st, d)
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
    return zs, os_, (r00, r01, r02, r10, r11, r12, r20, r21, r22), (px, py, pz)


def _link(i: int, theta: float) -> FloatArray:
    return dh_transform(theta, D_M[i], A_M[i], ALPHA_RAD[i])


def _inv(T: FloatArray) -> FloatArray:
    """Inverse of a rigid transform. Shape (4, 4)."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


class IkSolution(NamedTuple):
    """One closed-form branch: ``q`` [rad] (each in [−π, π]) and its signs (shoulder, wrist, elbow) = ±1."""

    q: FloatArray
    shoulder: int
    wrist: int
    elbow: int


def inverse(T_world_flange: FloatArray, tol: float = 1e-12) -> list[IkSolution]:
    """Every UR5 configuration with this flange pose (closed form, up to 8 branches).

    The spherical-wrist-free geometry of the UR arms (Hawkins, "Analytic inverse kinematics for
    the Universal Robots UR-5/UR-10 arms", 2013), in our DH frames: with ``p`` the flange origin,
    ``z`` its z axis and ``p_5 = p − d_6 z`` (the wrist centre of joints 5–6),

        θ_1 = atan2(p_5y, p_5x) ± acos(d_4 / |p_5,xy|) + π/2
        θ_5 = ± acos((p_x sin θ_1 − p_y cos θ_1 − d_4) / d_6)
        θ_6 = atan2((−R_01 s_1 + R_11 c_1) / s_5, (R_00 s_1 − R_10 c_1) / s_5)

    then the planar elbow from ``T_14 = T_01⁻¹ T_06 T_56⁻¹ T_45⁻¹`` (joints 2–4 turn about parallel
    axes; frame 4's origin lies at ``(x, y) = (a_2 c_2 + a_3 c_23, a_2 s_2 + a_3 s_23)`` in frame 1):

        θ_3 = ± acos((x² + y² − a_2² − a_3²) / (2 a_2 a_3)),   θ_2 = atan2(y, x) − atan2(a_3 s_3, a_2 + a_3 c_3)

    and θ_4 from ``T_34 = T_23⁻¹ T_12⁻¹ T_14``. A branch whose
    acos argument leaves [−1, 1] by more than ``tol`` does not exist (out of reach); at
    ``sin θ_5 = 0`` (wrist singular) θ_6 is not determined and is set to 0.

    Args:
        T_world_flange: the flange pose. Shape (4, 4).
    Returns:
        The branches that exist, each with ``q`` of shape (6,) wrapped into [−π, π].
    """
    T = np.asarray(T_world_flange, dtype=float)
    R = T[:3, :3]
    p = T[:3, 3]
    d1, _, _, d4, _, d6 = D_M
    a2, a3 = A_M[1], A_M[2]
    p5 = p - d6 * R[:, 2]
    r_xy = math.hypot(float(p5[0]), float(p5[1]))
    if r_xy < d4 - tol:
        return []
    phi = math.acos(min(1.0, d4 / r_xy))
    psi = math.atan2(float(p5[1]), float(p5[0]))
    out: list[IkSolution] = []
    for shoulder in (1, -1):
        t1 = psi + shoulder * phi + math.pi / 2
        s1, c1 = math.sin(t1), math.cos(t1)
        arg5 = (float(p[0]) * s1 - float(p[1]) * c1 - d4) / d6
        if abs(arg5) > 1.0 + tol:
            continue
        base5 = math.acos(max(-1.0, min(1.0, arg5)))
        for wrist in (1, -1):
            t5 = wrist * base5
            s5 = math.sin(t5)
            if abs(s5) < 1e-12:
                t6 = 0.0
            else:
                t6 = math.atan2(
                    (-float(R[0, 1]) * s1 + float(R[1, 1]) * c1) / s5, (float(R[0, 0]) * s1 - float(R[1, 0]) * c1) / s5
                )
            T14 = _inv(_link(0, t1)) @ T @ _inv(_link(5, t6)) @ _inv(_link(4, t5))
            px, py = float(T14[0, 3]), float(T14[1, 3])
            r2 = px * px + py * py
            arg3 = (r2 - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(arg3) > 1.0 + tol:
                continue
            base3 = math.acos(max(-1.0, min(1.0, arg3)))
            for elbow in (1, -1):
                t3 = elbow * base3
                t2 = math.atan2(py, px) - math.atan2(a3 * math.sin(t3), a2 + a3 * math.cos(t3))
                T34 = _inv(_link(2, t3)) @ _inv(_link(1, t2)) @ T14
                t4 = math.atan2(float(T34[1, 0]), float(T34[0, 0]))
                q = np.array([math.remainder(v, 2 * math.pi) for v in (t1, t2, t3, t4, t5, t6)])
                out.append(IkSolution(q, shoulder, wrist, elbow))
    return out
