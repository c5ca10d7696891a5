"""The coupled 7-DoF robot: UR5 + actuation unit + straight shaft + snake (brief §3, report eq. 5–6).

Generalized coordinates ``q = [θ_1..θ_6 (rad), q_sdm (m)]``, shape (7,).

Tool frames, all rigidly attached to the UR5 flange (DH frame 6) with the same orientation:

    T_flange_shaftstart = Trans_z(L_au)            (end of the 30 cm actuation unit)
    T_flange_snakebase  = Trans_z(L_au + L_shaft)  (end of the straight shaft)

so the shaft axis is the flange z axis ``a = R_world_flange[:, 2]`` and the snake bends in the
flange x–z plane. With the fitted snake tip ``p_base_tip = (p_x, 0, p_z)``:

    p_world_tip = p_world_snakebase + R_world_flange · p_base_tip                  (eq. 5)
    v_tip = v_base + R · ṗ_base_tip + ω_base × (R · p_base_tip)
    J_tip = [ z_i × (p_tip − o_i) | R · dp_base_tip/dq_sdm ] ∈ R^{3×7}               (eq. 6)

The shaft point closest to the RCM point ``r``: with the shaft start ``p_s`` and axis ``a``,
``s = (r − p_s)·a`` (arc length from the shaft start), ``c = p_s + s a``, ``u = r − c``.
Its total derivative (the point slides along the shaft as the shaft moves) is

    ∂c/∂θ_i = z_i × (c − o_i) + a · ∂s/∂θ_i,
    ∂s/∂θ_i = −a·(z_i × (p_s − o_i)) + (r − p_s)·(z_i × a),

and ``∂c/∂q_sdm = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from workstation.kinematics import ur5
from workstation.kinematics.snake import SnakeModel

FloatArray = NDArray[np.float64]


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
    """

    actuation_len_m: float = 0.30
    shaft_len_m: float = 0.08
    shaft_margin_m: float = 0.005
    outer_diameter_m: float = 0.006

    @property
    def flange_to_snakebase_m(self) -> float:
        return self.actuation_len_m + self.shaft_len_m

    def T_flange_snakebase(self) -> FloatArray:
        """Pose of the snake base in the flange frame. Shape (4, 4)."""
        T = np.eye(4)
        T[2, 3] = self.flange_to_snakebase_m
        return T


@dataclass(frozen=True, slots=True)
class CoupledState:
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


@dataclass(frozen=True, slots=True)
class ClosestPoint:
    """The shaft-axis point closest to the RCM point ``r``.

    Attributes:
        c: the point [m]. Shape (3,).
        s: its arc length from the shaft start [m] (``0`` = shaft start, ``L_shaft`` = snake base).
        u: ``r − c`` [m]; ``|u|`` is the RCM distance. Shape (3,).
        J_c: ``∂c/∂q``. Shape (3, 7).
        ds_dq: ``∂s/∂q``. Shape (7,).
        da_dq: ``∂a/∂q`` of the shaft axis. Shape (3, 7).
    """

    c: FloatArray
    s: float
    u: FloatArray
    J_c: FloatArray
    ds_dq: FloatArray
    da_dq: FloatArray

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.u))


def _check_q(q: FloatArray) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise KinematicsError(f"q must have shape (7,) = 6 UR5 joints [rad] + cable [m], got {q.shape}")
    return q


class CoupledRobot:
    """Forward kinematics and Jacobians of UR5 + tool + fitted snake."""

    def __init__(self, snake: SnakeModel, tool: ToolGeometry | None = None) -> None:
        self.snake = snake
        self.tool = tool or ToolGeometry()

    def evaluate(self, q: FloatArray) -> CoupledState:
        """Tip position and the 3×7 tip Jacobian at ``q`` (eq. 5–6). No input checks (hot path)."""
        arm = ur5.axes_and_flange(q)
        R = arm.R
        a = R[:, 2]
        p_s = arm.p + self.tool.actuation_len_m * a
        p_b = arm.p + self.tool.flange_to_snakebase_m * a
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
