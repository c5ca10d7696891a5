"""The coupled 7-DoF robot: UR5 + actuation unit + straight shaft + snake (report eq. 5–6).

``q = [θ_1..θ_6 (rad), q_sdm (m)]``. The tool is rigid on the flange (DH frame 6):
``T_flange_snakebase = Trans(o) Trans_z(L_au + L_shaft)`` (``o``: a calibrated mount offset, else 0),
the shaft axis ``a = R_world_flange[:, 2]``,
the snake bending in the flange x–z plane. With the snake tip ``p_base_tip = (p_x, 0, p_z)``:

    p_world_tip = p_world_snakebase + R_world_flange · p_base_tip                 (eq. 5)
    J_tip = [ z_i × (p_tip − o_i) | R · dp_base_tip/dq_sdm ] ∈ R^{3×7}             (eq. 6)

The shaft point closest to the RCM point ``r``: ``s = (r − p_s)·a``, ``c = p_s + s a``,
``u = r − c``, with ``∂c/∂θ_i = z_i × (c − o_i) + a ∂s/∂θ_i`` (it slides along the shaft) and
``∂c/∂q_sdm = 0``. Derivation: ``docs/kinematics.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics import ur5
from workstation.kinematics.snake import SnakeModel


class KinematicsError(ValueError):
    """Invalid input to the kinematics (shape, non-finite values)."""


@dataclass(frozen=True, slots=True)
class ToolGeometry:
    """Rigid geometry of the tool carried by the UR5 [m].

    Attributes:
        actuation_len_m: flange → start of the straight shaft (the actuation unit, report: 30 cm).
        shaft_len_m: length of the straight shaft, shaft start → snake base.
        shaft_margin_m: the RCM must stay at least this far inside the shaft's ends.
        outer_diameter_m: tube outer diameter (6 mm).
        mount_offset_m: the whole tool translated by this in the flange frame (a pivot calibration's
            correction, ``control.pivot_calibration``; zero: the nominal mount). Shape (3,).
    """

    actuation_len_m: float = 0.30
    shaft_len_m: float = 0.09
    shaft_margin_m: float = 0.004
    outer_diameter_m: float = 0.006
    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def flange_to_snakebase_m(self) -> float:
        return self.actuation_len_m + self.shaft_len_m

    def T_flange_snakebase(self) -> FloatArray:
        """Pose of the snake base in the flange frame. Shape (4, 4)."""
        T = np.eye(4)
        T[:3, 3] = self.mount_offset_m
        T[2, 3] += self.flange_to_snakebase_m
        return T

    @property
    def offset(self) -> tuple[float, float, float] | None:
        """``mount_offset_m``, or None when it is zero (the nominal tool: its arithmetic untouched)."""
        o = self.mount_offset_m
        return None if o == (0.0, 0.0, 0.0) else (float(o[0]), float(o[1]), float(o[2]))


class CoupledState(NamedTuple):
    """Kinematic quantities of the coupled robot at one configuration (world frame, SI).

    Attributes:
        q: configuration. Shape (7,).
        arm: UR5 joint axes and flange pose.
        axis: shaft axis ``a`` (unit, pointing from the flange toward the snake). Shape (3,).
        p_shaft_start: start of the straight shaft [m]. Shape (3,).
        p_snakebase: snake base (end of the straight shaft) [m]. Shape (3,).
        p_tip: tip of the fitted snake model [m]. Shape (3,).
        J_tip: tip position Jacobian [m/rad | m/m]. Shape (3, 7).
    """

    q: FloatArray
    arm: ur5.ArmKinematics
    axis: FloatArray
    p_shaft_start: FloatArray
    p_snakebase: FloatArray
    p_tip: FloatArray
    J_tip: FloatArray


class ClosestPoint(NamedTuple):
    """The shaft-axis point closest to the RCM point ``r``.

    Attributes:
        c: the point [m]. Shape (3,).
        s: its arc length from the shaft start [m] (``0`` = shaft start, ``L_shaft`` = snake base).
        u: ``r − c`` [m]; ``|u|`` is the RCM distance. Shape (3,).
        J_c: ``∂c/∂q``. Shape (3, 7).
        ds_dq: ``∂s/∂q``. Shape (7,).
        da_dq: ``∂a/∂q`` of the shaft axis. Shape (3, 7).
        J_c_u: ``[J_c | u]`` side by side (None unless made by ``linearize``). Shape (3, 8).
    """

    c: FloatArray
    s: float
    u: FloatArray
    J_c: FloatArray
    ds_dq: FloatArray
    da_dq: FloatArray
    J_c_u: FloatArray | None = None

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.u))


class ManyStates(NamedTuple):
    """``RobotModel.evaluate_many``: what a recorded frame needs of many configurations (world, SI).

    Attributes:
        R: ``R_world_flange``. Shape (N, 3, 3).
        p_snakebase: snake base [m]. Shape (N, 3).
        p_tip: tip of the fitted snake model [m]. Shape (N, 3).
        rcm_dist: distance of the RCM point from the shaft axis [m]. Shape (N,).
    """

    R: FloatArray
    p_snakebase: FloatArray
    p_tip: FloatArray
    rcm_dist: FloatArray


def _check_q(q: FloatArray) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise KinematicsError(f"q must have shape (7,) = 6 UR5 joints [rad] + cable [m], got {q.shape}")
    return q


class RobotModel:
    """Forward kinematics and Jacobians of UR5 + tool + fitted snake."""

    def __init__(self, snake: SnakeModel, tool: ToolGeometry | None = None) -> None:
        self.snake = snake
        self.tool = tool or ToolGeometry()
        self._fk_key = b""
        self._fk_val: tuple[list[float], list[float], tuple[float, ...], tuple[float, float, float]] | None = None

    def _fk(self, q: FloatArray) -> tuple[list[float], list[float], tuple[float, ...], tuple[float, float, float]]:
        """``ur5.fk_scalar`` with a one-entry cache: a control step checks the FK of its result, and
        the next step linearizes at that same configuration."""
        key = np.asarray(q[:6], dtype=float).tobytes()
        if key != self._fk_key or self._fk_val is None:
            self._fk_val = ur5.fk_scalar(q)
            self._fk_key = key
        return self._fk_val

    def _origin(self, R: tuple[float, ...], fp: tuple[float, float, float]) -> tuple[float, float, float]:
        """The tool's origin (on the shaft axis, level with the flange) [m]: the flange ``fp``, moved by
        ``R · mount_offset_m`` when the tool has an offset (``R`` row-major, 9 values)."""
        o = self.tool.offset
        if o is None:
            return fp
        ox, oy, oz = o
        return (
            fp[0] + (R[0] * ox + R[1] * oy + R[2] * oz),
            fp[1] + (R[3] * ox + R[4] * oy + R[5] * oz),
            fp[2] + (R[6] * ox + R[7] * oy + R[8] * oz),
        )

    def _origin_array(self, R: FloatArray, p: FloatArray) -> FloatArray:
        """``_origin`` of one flange pose (``R`` (3, 3), ``p`` (3,)) or many (``R`` (N, 3, 3), ``p`` (N, 3))."""
        o = self.tool.offset
        return p if o is None else p + R @ np.array(o)

    def evaluate(self, q: FloatArray) -> CoupledState:
        """Tip position and the 3×7 tip Jacobian at ``q`` (eq. 5–6). No input checks (hot path)."""
        arm = ur5.axes_and_flange(q)
        R = arm.R
        a = R[:, 2]
        p0 = self._origin_array(R, arm.p)
        p_s = p0 + self.tool.actuation_len_m * a
        p_b = p0 + self.tool.flange_to_snakebase_m * a
        px, pz, dpx, dpz = self.snake.tip(float(q[6]))
        p_tip = p_b + R[:, 0] * px + R[:, 2] * pz
        J = np.empty((3, 7))
        J[:, :6] = arm.point_jacobian(p_tip)
        J[:, 6] = R[:, 0] * dpx + R[:, 2] * dpz
        return CoupledState(q=q, arm=arm, axis=a, p_shaft_start=p_s, p_snakebase=p_b, p_tip=p_tip, J_tip=J)

    def state(self, q: FloatArray) -> CoupledState:
        """``evaluate`` with input validation."""
        q = _check_q(q)
        if not np.all(np.isfinite(q)):
            raise KinematicsError(f"q must be finite, got {q}")
        return self.evaluate(q)

    def tip_position(self, q: FloatArray) -> FloatArray:
        """``p_world_tip`` of the fitted model [m]. Shape (3,)."""
        return self.state(q).p_tip

    def tip_jacobian_6x7(self, q: FloatArray) -> FloatArray:
        """Full 6×7 tip Jacobian ``[J_v; J_ω]`` (report eq. 6; ω_tip = ω_base). Shape (6, 7)."""
        st = self.state(q)
        J = np.zeros((6, 7))
        J[:3] = st.J_tip
        J[3:, :6] = st.arm.z.T
        return J

    def T_world_snakebase(self, q: FloatArray) -> FloatArray:
        """Pose of the snake base in the world. Shape (4, 4)."""
        st = self.state(q)
        T = np.eye(4)
        T[:3, :3] = st.arm.R
        T[:3, 3] = st.p_snakebase
        return T

    def linearize(self, q: FloatArray, r_world: FloatArray) -> tuple[CoupledState, ClosestPoint]:
        """``evaluate(q)`` and ``closest_point(·, r)`` fused in plain floats (the controller's hot path).

        Same quantities and equations as the two separate calls (a test checks they agree);
        written out per joint because small numpy operations cost ~1 µs each here.
        """
        zs, os_, R, fp = self._fk(q)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        fx, fy, fz = self._origin(R, fp)
        ax, ay, az = r02, r12, r22
        la = self.tool.actuation_len_m
        lb = self.tool.flange_to_snakebase_m
        psx, psy, psz = fx + la * ax, fy + la * ay, fz + la * az
        pbx, pby, pbz = fx + lb * ax, fy + lb * ay, fz + lb * az
        sx, sz, dsx, dsz = self.snake.tip(float(q[6]))
        tx, ty, tz = pbx + r00 * sx + r02 * sz, pby + r10 * sx + r12 * sz, pbz + r20 * sx + r22 * sz
        rx, ry, rz = float(r_world[0]), float(r_world[1]), float(r_world[2])
        wx, wy, wz = rx - psx, ry - psy, rz - psz
        s = wx * ax + wy * ay + wz * az
        cx, cy, cz = psx + s * ax, psy + s * ay, psz + s * az
        J = [0.0] * 21
        Jc = [0.0] * 21
        da = [0.0] * 21
        ds = [0.0] * 7
        for i in range(6):
            k = 3 * i
            zx, zy, zz = zs[k], zs[k + 1], zs[k + 2]
            ox, oy, oz = os_[k], os_[k + 1], os_[k + 2]
            dx, dy, dz = tx - ox, ty - oy, tz - oz
            J[i], J[7 + i], J[14 + i] = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx
            ex, ey, ez = psx - ox, psy - oy, psz - oz
            jx, jy, jz = zy * ez - zz * ey, zz * ex - zx * ez, zx * ey - zy * ex
            vx, vy, vz = zy * az - zz * ay, zz * ax - zx * az, zx * ay - zy * ax
            d_i = -(jx * ax + jy * ay + jz * az) + (vx * wx + vy * wy + vz * wz)
            ds[i] = d_i
            Jc[i], Jc[7 + i], Jc[14 + i] = jx + s * vx + ax * d_i, jy + s * vy + ay * d_i, jz + s * vz + az * d_i
            da[i], da[7 + i], da[14 + i] = vx, vy, vz
        J[6], J[13], J[20] = r00 * dsx + r02 * dsz, r10 * dsx + r12 * dsz, r20 * dsx + r22 * dsz
        # One array for everything (one allocation instead of fifteen), then views into it.
        # [J_c | u] sit side by side so the RCM rows and the centering task each take one product.
        buf = np.array(
            (
                *zs,
                *os_,
                *R,
                *fp,  # 0:48 arm
                ax,
                ay,
                az,
                psx,
                psy,
                psz,
                pbx,
                pby,
                pbz,
                tx,
                ty,
                tz,  # 48:60
                *J,  # 60:81
                cx,
                cy,
                cz,  # 81:84
                *Jc[0:7],
                rx - cx,
                *Jc[7:14],
                ry - cy,
                *Jc[14:21],
                rz - cz,  # 84:108
                *ds,
                *da,  # 108:115, 115:136
            )
        )
        arm = ur5.ArmKinematics(
            z=buf[0:18].reshape(6, 3), o=buf[18:36].reshape(6, 3), R=buf[36:45].reshape(3, 3), p=buf[45:48]
        )
        state = CoupledState(
            q=q,
            arm=arm,
            axis=buf[48:51],
            p_shaft_start=buf[51:54],
            p_snakebase=buf[54:57],
            p_tip=buf[57:60],
            J_tip=buf[60:81].reshape(3, 7),
        )
        J_c_u = buf[84:108].reshape(3, 8)
        cp = ClosestPoint(
            c=buf[81:84],
            s=s,
            u=J_c_u[:, 7],
            J_c=J_c_u[:, :7],
            ds_dq=buf[108:115],
            da_dq=buf[115:136].reshape(3, 7),
            J_c_u=J_c_u,
        )
        return state, cp

    def evaluate_many(self, qs: FloatArray, r_world: FloatArray) -> ManyStates:
        """``evaluate`` and the RCM distance of many configurations, vectorized (no Jacobians); equal to
        ``evaluate`` and ``closest_point(·, r)`` to the last bits, not bit for bit.

        Args:
            qs: configurations, one per row. Shape (N, 7).
            r_world: the RCM point [m]. Shape (3,).
        """
        qs = np.asarray(qs, dtype=float)
        if qs.ndim != 2 or qs.shape[1] != 7:
            raise KinematicsError(f"qs must have shape (N, 7), got {qs.shape}")
        R, p = ur5.flange_poses(qs)
        a = R[:, :, 2]
        p = self._origin_array(R, p)
        p_s = p + self.tool.actuation_len_m * a
        p_b = p + self.tool.flange_to_snakebase_m * a
        tips = np.array([self.snake.tip(float(v))[:2] for v in qs[:, 6]]).reshape(-1, 2)
        p_tip = p_b + R[:, :, 0] * tips[:, :1] + a * tips[:, 1:]
        w = np.asarray(r_world, dtype=float) - p_s
        s = np.einsum("ni,ni->n", w, a)
        u = w - s[:, None] * a
        return ManyStates(R=R, p_snakebase=p_b, p_tip=p_tip, rcm_dist=np.linalg.norm(u, axis=1))

    def shaft_arc_m(self, q: FloatArray, r_world: FloatArray) -> float:
        """``closest_point(evaluate(q), r).s`` [m] by the same operations (the same bits), without the
        Jacobians: the arc length of the shaft point closest to ``r`` from the shaft start."""
        arm = ur5.axes_and_flange(q)
        a = arm.R[:, 2]
        p_s = self._origin_array(arm.R, arm.p) + self.tool.actuation_len_m * a
        return float((r_world - p_s) @ a)

    def rcm_distance(self, q: FloatArray, r_world: FloatArray) -> float:
        """Distance from ``r_world`` to the shaft axis at ``q`` [m] (FK only, no Jacobians)."""
        return self.rcm_distance_and_tip(q, r_world)[0]

    def rcm_distance_and_tip(self, q: FloatArray, r_world: FloatArray) -> tuple[float, FloatArray]:
        """``(distance from r to the shaft axis [m], model tip [m])`` at ``q``, from the FK alone."""
        _, _, R, fp = self._fk(q)
        fp = self._origin(R, fp)
        ax, ay, az = R[2], R[5], R[8]
        wx, wy, wz = float(r_world[0]) - fp[0], float(r_world[1]) - fp[1], float(r_world[2]) - fp[2]
        s = wx * ax + wy * ay + wz * az
        ux, uy, uz = wx - s * ax, wy - s * ay, wz - s * az
        lb = self.tool.flange_to_snakebase_m
        sx, sz, _, _ = self.snake.tip(float(q[6]))
        tip = np.array(
            (
                fp[0] + lb * ax + R[0] * sx + ax * sz,
                fp[1] + lb * ay + R[3] * sx + ay * sz,
                fp[2] + lb * az + R[6] * sx + az * sz,
            )
        )
        return math.sqrt(ux * ux + uy * uy + uz * uz), tip

    @staticmethod
    def closest_point(st: CoupledState, r_world: FloatArray) -> ClosestPoint:
        """Closest shaft-axis point to ``r_world`` and its Jacobians (module docstring)."""
        a = st.axis
        p_s = st.p_shaft_start
        w = r_world - p_s
        s = float(w @ a)
        c = p_s + s * a
        arm = st.arm
        z = arm.z
        # z_i × a for every joint (the axis' rate), written out. Shape (6, 3).
        za = np.column_stack(
            (
                z[:, 1] * a[2] - z[:, 2] * a[1],
                z[:, 2] * a[0] - z[:, 0] * a[2],
                z[:, 0] * a[1] - z[:, 1] * a[0],
            )
        )
        J_ps = arm.point_jacobian(p_s)  # (3, 6)
        ds = -(a @ J_ps) + za @ w  # (6,)
        J_c = np.zeros((3, 7))
        # z_i × (c − o_i) = z_i × (p_s − o_i) + s (z_i × a)
        J_c[:, :6] = J_ps + s * za.T + np.outer(a, ds)
        ds_dq = np.zeros(7)
        ds_dq[:6] = ds
        da = np.zeros((3, 7))
        da[:, :6] = za.T
        return ClosestPoint(c=c, s=s, u=r_world - c, J_c=J_c, ds_dq=ds_dq, da_dq=da)
