"""MCAP topics of a telemetry recording and their JSON schemas (world frame, SI units).

Every message is JSON (``json`` messages, ``jsonschema`` schemas); the visual channels use
Foxglove's well-known schemas so Foxglove shows them without configuration: ``/state``
(``sdm.State`` = ``StateOut``, every period), ``/joint_states``, ``/tf`` (world → flange →
snakebase → tip, world → rcm), ``/tip``, ``/target``, ``/reference`` (``foxglove.PoseInFrame``),
``/events`` (``foxglove.Log``), ``/paths`` (``foxglove.PosesInFrame``), ``/coverage`` (``sdm.Coverage``:
the lesion's coverage when it changed, its covered mask at most once a second). Timestamps are
nanoseconds since the Unix epoch: the loop's wall-clock start plus the snapshot's ``t_s``.
The table of topics, rates and contents: ``docs/recordings.md``.
"""

from __future__ import annotations

import json
import math
from typing import Any

from workstation.core import StateOut
from workstation.kinematics import JOINT_NAMES as UR5_JOINT_NAMES

#: MCAP profile string of these files (empty = no ROS profile) and our metadata record's name.
PROFILE = ""
METADATA_NAME = "sdm.recording"

STATE = "/state"
JOINT_STATES = "/joint_states"
TF = "/tf"
TIP = "/tip"
TARGET = "/target"
REFERENCE = "/reference"
EVENTS = "/events"
PATHS = "/paths"
COVERAGE = "/coverage"

#: Names of the joints in ``/joint_states`` (DH joints 1..6, then the cable).
JOINT_NAMES = (*UR5_JOINT_NAMES, "q_sdm")


# foxglove.Log levels.
LOG_INFO = 2
LOG_WARNING = 3
LOG_ERROR = 4

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_VEC3 = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {k: {"type": "number"} for k in "xyz"},
}
_POINT3 = {**_VEC3, "title": "foxglove.Point3"}
_QUAT = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {k: {"type": "number"} for k in "xyzw"},
}
_POSE = {"type": "object", "title": "foxglove.Pose", "properties": {"position": _VEC3, "orientation": _QUAT}}
_FRAME_TRANSFORM = {
    "type": "object",
    "title": "foxglove.FrameTransform",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "sdm.State": {**StateOut.model_json_schema(), "title": "sdm.State"},
    "sdm.Coverage": {
        "type": "object",
        "title": "sdm.Coverage",
        "description": "What the tool has swept of the lesion (GET /api/v1/coverage): voxels within radius_m "
        "of the true tip's path; not the reach plan's coverage",
        "properties": {
            "timestamp": _TIME,
            "t_s": {"type": "number", "description": "the loop's time of the last state written before it [s]"},
            "seq": {"type": "integer", "description": "the last period swept"},
            "fraction": {"type": "number", "minimum": 0, "maximum": 1},
            "n_covered": {"type": "integer"},
            "n_voxels": {"type": "integer", "description": "voxels inside the lesion"},
            "voxel_m": {"type": "number"},
            "radius_m": {"type": "number"},
            "hole_index": {"type": "integer"},
            "shape": {"type": "array", "items": {"type": "integer"}, "minItems": 3, "maxItems": 3},
            "origin_m": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
            "covered_mask": {
                "type": ["string", "null"],
                "description": "base64 of the covered voxels, bits in C order over shape (numpy packbits); "
                "null between the masks",
            },
            "inside_mask": {"type": ["string", "null"], "description": "the same for the inside voxels"},
        },
    },
    "sdm.JointState": {
        "type": "object",
        "title": "sdm.JointState",
        "description": "Joint positions: 6 UR5 joints [rad], then the cable displacement q_sdm [m]",
        "properties": {
            "timestamp": _TIME,
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}},
        },
    },
    "foxglove.FrameTransforms": {
        "type": "object",
        "title": "foxglove.FrameTransforms",
        "properties": {"transforms": {"type": "array", "items": _FRAME_TRANSFORM}},
    },
    "foxglove.PoseInFrame": {
        "type": "object",
        "title": "foxglove.PoseInFrame",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.Log": {
        "type": "object",
        "title": "foxglove.Log",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
            "kind": {"type": "string", "description": "event kind (see workstation.recording.events)"},
            "seq": {"type": "integer", "description": "period counter of the snapshot that showed it"},
            "t_s": {"type": "number", "description": "time since the loop started [s]"},
        },
    },
    "foxglove.PosesInFrame": {
        "type": "object",
        "title": "foxglove.PosesInFrame",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
            "path_id": {"type": "integer"},
            "speed_m_s": {"type": "number", "description": "tip speed along the path [m/s]"},
            "closed": {"type": "boolean"},
        },
    },
}

#: topic → schema name.
TOPICS: dict[str, str] = {
    STATE: "sdm.State",
    JOINT_STATES: "sdm.JointState",
    TF: "foxglove.FrameTransforms",
    TIP: "foxglove.PoseInFrame",
    TARGET: "foxglove.PoseInFrame",
    REFERENCE: "foxglove.PoseInFrame",
    EVENTS: "foxglove.Log",
    PATHS: "foxglove.PosesInFrame",
    COVERAGE: "sdm.Coverage",
}


def stamp(t_ns: int) -> dict[str, int]:
    """``{sec, nsec}`` of a time in ns since the epoch."""
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def pose_in_world(t_ns: int, p: Any) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame`` at point ``p`` [m] (world), identity orientation."""
    return {
        "timestamp": stamp(t_ns),
        "frame_id": "world",
        "pose": {
            "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def quat_xyzw(R: Any) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix ``R`` (3×3, any nested sequence)."""
    m00, m01, m02 = float(R[0][0]), float(R[0][1]), float(R[0][2])
    m10, m11, m12 = float(R[1][0]), float(R[1][1]), float(R[1][2])
    m20, m21, m22 = float(R[2][0]), float(R[2][1]), float(R[2][2])
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s


def transform(t_ns: int, parent: str, child: str, p: Any, R: Any | None = None) -> dict[str, Any]:
    """A ``foxglove.FrameTransform``: pose of ``child`` in ``parent`` (translation ``p`` [m], rotation ``R``)."""
    x, y, z, w = (0.0, 0.0, 0.0, 1.0) if R is None else quat_xyzw(R)
    return {
        "timestamp": stamp(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "rotation": {"x": x, "y": y, "z": z, "w": w},
    }


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name]).encode()
