"""Posing the UR5's URDF frames in viser fast: only the six joint rotations change.

``viser.extras.ViserUrdf.update_cfg`` recomputes every link transform through yourdfpy's scene
graph and re-sends every frame's pose: it would be most of the scene thread's work. For a chain
of revolute joints each joint frame's pose in its parent is ``T_origin · Rot(axis, q)``: the
position never changes and the rotation is the quaternion product
``q_origin ⊗ (cos(q/2), sin(q/2)·axis)``. ``UrdfPoser`` sets every frame's constant part once,
precomputes ``q_origin`` and the axis per actuated joint, and then sets only the six ``wxyz``
(scalar-first, as viser) — same result, tested against ``update_cfg``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from workstation.core import FloatArray


def wxyz_from_matrix(R: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) of the rotation matrix ``R`` (3×3), w ≥ 0."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_mul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


class UrdfPoser:
    """Sets a ``ViserUrdf``'s joint frames for a configuration, touching only what moves.

    Args:
        viser_urdf: a ``viser.extras.ViserUrdf`` built with visual meshes only (its joint frames
            follow ``urdf.joint_map`` order, as ``update_cfg`` assumes).
    Raises:
        ValueError: a joint type other than revolute / continuous / fixed (prismatic or mimic
            joints would move frame positions: use ``update_cfg``).
    """

    def __init__(self, viser_urdf: Any) -> None:
        urdf = viser_urdf._urdf  # the ViserUrdf's own yourdfpy model and frames (same order)
        frames = viser_urdf._joint_frames
        joints = list(urdf.joint_map.values())
        if len(frames) != len(joints):
            raise ValueError("build the ViserUrdf with visual meshes only")
        names = list(urdf.actuated_joint_names)
        self._moving: list[tuple[Any, int, FloatArray, FloatArray]] = []
        scale = float(viser_urdf._scale)
        for joint, frame in zip(joints, frames, strict=True):
            if joint.type not in ("fixed", "revolute", "continuous") or joint.mimic is not None:
                raise ValueError(f"joint {joint.name} is {joint.type}: only revolute chains are posed here")
            T0 = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            q0 = wxyz_from_matrix(T0[:3, :3])
            frame.position = T0[:3, 3] * scale  # constant for fixed and revolute joints
            frame.wxyz = q0
            if joint.type != "fixed":
                axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
                self._moving.append((frame, names.index(joint.name), q0, axis / np.linalg.norm(axis)))
        self._shown: FloatArray | None = None

    def update(self, cfg: ArrayLike) -> None:
        """Pose the frames for the URDF joint positions ``cfg`` [rad] (``actuated_joint_names`` order)."""
        c = np.asarray(cfg, dtype=float)
        if self._shown is not None and np.array_equal(c, self._shown):
            return
        for frame, i, q0, axis in self._moving:
            h = 0.5 * c[i]
            frame.wxyz = quat_mul(q0, np.concatenate([[np.cos(h)], np.sin(h) * axis]))
        self._shown = c.copy()
