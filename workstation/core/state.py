"""The state the control loop publishes every period, and the columns of a run's ``frames.csv``.

``Snapshot`` is the one definition of the published state: the shared-memory ring, the API's
``StateOut`` and the recordings' ``/state`` channel are built from its fields.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, get_type_hints

import numpy as np

from workstation.core.types import FloatArray


class Mode(StrEnum):
    """What the loop is doing."""

    DISABLED = "disabled"  # motion not enabled: nothing is commanded
    IDLE = "idle"  # enabled, reference at the goal
    TRACKING = "tracking"  # enabled, reference moving toward a posted target
    PATH = "path"  # enabled, running a path
    HOLD = "hold"  # enabled, the last solve failed: holding still
    ESTOP = "estop"  # e-stop latched
    FAULT = "fault"  # a link or the robot forbids motion (see ``Snapshot.fault``)


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Immutable state of the loop after one period (world frame, SI units).

    Each field's meaning, unit and shape is annotated on it (``field_doc``); the API's
    ``StateOut`` takes its descriptions from there.
    """

    seq: Annotated[int, "period counter (0 = before the first period)"]
    t_s: Annotated[float, "time since the loop started [s]"]
    q: Annotated[FloatArray, "configuration: 6 joints [rad], then the cable [m]. Shape (7,)"]
    tip_m: Annotated[
        FloatArray,
        "tip of the physical snake [m]. Shape (3,). In simulation the plant's; on hardware the plant "
        "model at the measured q (an estimate: there is no tip sensor)",
    ]
    model_tip_m: Annotated[FloatArray, "tip of the fitted model at q [m]. Shape (3,)"]
    target_m: Annotated[FloatArray, "the goal the reference moves toward (posted target or path point) [m]"]
    reference_m: Annotated[FloatArray, "the rate-limited reference handed to the controller [m]. Shape (3,)"]
    tip_error_m: Annotated[float, "|tip − reference| [m]"]
    rcm_m: Annotated[FloatArray, "the RCM point (center of the current screw hole) [m]. Shape (3,)"]
    entry_axis: Annotated[FloatArray, "the hole's unit axis into the body. Shape (3,)"]
    rcm_distance_m: Annotated[float, "distance of the shaft axis from the RCM point [m]"]
    eps_m: Annotated[float, "the RCM tolerance ε [m]"]
    cable_m: Annotated[float, "cable displacement q_sdm [m]"]
    status: Annotated[str, "solver status of the last step ('none' when not stepping)"]
    message: Annotated[str, "why the last step held (empty when it did not)"]
    solve_us: Annotated[float, "QP time of the last step [µs]"]
    step_us: Annotated[float, "wall time of the last controller step [µs]"]
    period_s: Annotated[float, "the last measured loop period [s]"]
    period_mean_s: Annotated[float, "mean loop period over the last second [s]"]
    period_max_s: Annotated[float, "largest loop period over the last second [s]"]
    rate_hz: Annotated[float, "nominal loop rate [Hz]"]
    mode: Annotated[str, "what the loop is doing: a Mode value"]
    enabled: Annotated[bool, "motion enabled by the holder"]
    estop: Annotated[bool, "e-stop latched"]
    holder: Annotated[str | None, "who holds the control lease (None: nobody)"]
    hole_index: Annotated[int, "screw hole the tool is docked in (index in Anatomy.holes(), GET /entries)"]
    path_progress: Annotated[float, "fraction of the running path done, 0..1 (0 when none)"]
    tip_speed_m_s: Annotated[float, "tip speed limit in force [m/s]"]
    held_steps: Annotated[int, "failed (held) steps since start"]
    path_id: Annotated[int, "id of the running path (0 = none)"] = 0
    arm_link: Annotated[str, "arm link: disconnected, connecting, ready, moving or fault (sim: simulated)"] = "sim"
    cable_link: Annotated[str, "cable drive link: disconnected, connecting, ready, moving or fault"] = "sim"
    fault: Annotated[str, "why motion cannot run now (lost link, protective stop, drive fault); '' if none"] = ""
    wall_s: Annotated[float, "wall-clock time at the start of the period (Unix epoch) [s]"] = 0.0
    hardware: Annotated[bool, "true: the real robot (network drivers); false: simulation"] = False
    heartbeat_age_s: Annotated[
        float, "time since the holder's last command or heartbeat [s] (0 when nobody holds control)"
    ] = 0.0
    stop_reason: Annotated[
        str, "why motion was last stopped while enabled (deadman, e-stop, release, fault); '' after enable"
    ] = ""
    tip_outside_lesion_m: Annotated[
        float, "signed distance of the tip (tip_m) from the lesion wall [m], > 0 outside"
    ] = 0.0
    wall_clearance_m: Annotated[
        float,
        "distance of the model tip from the nearest active fixture wall [m], > 0 on the allowed side "
        "(0 while no tip fixture is on: see fixtures)",
    ] = 0.0
    fixtures: Annotated[str, "the virtual fixtures on, comma-separated (tip_in_lesion, body_in_lesion, planes[i])"] = ""
    fixture_binding: Annotated[str, "the fixtures that bound the last step, comma-separated ('' none)"] = ""
    arm_late: Annotated[
        int, "late RTDE packages: episodes the arm's newest state was over 2 periods old (not a fault)"
    ] = 0
    arm_gap_max_s: Annotated[float, "largest age of the arm's newest state seen with the link up [s]"] = 0.0
    cable_late: Annotated[
        int, "late status frames and drive heartbeats: episodes over 2 of their periods old (not a fault)"
    ] = 0
    cable_gap_max_s: Annotated[float, "largest age of the cable drive's newest status seen with the link up [s]"] = 0.0
    feedback: Annotated[
        str,
        "what corrects the tracked tip: '' (nothing), else the tip sensor's state (its offset, or that "
        "no samples come and the model alone is tracked)",
    ] = ""


def field_doc(name: str) -> str:
    """The documentation (meaning, unit, shape) of ``Snapshot``'s field ``name``."""
    return str(get_type_hints(Snapshot, include_extras=True)[name].__metadata__[0])


def read_only(a: FloatArray | Sequence[float]) -> FloatArray:
    """A float copy of ``a`` that cannot be written (snapshot arrays are shared between readers)."""
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


#: Columns of ``frames.csv`` (one row per control period of a headless run), in order.
FRAME_COLUMNS = (
    "t_s",
    "q1",
    "q2",
    "q3",
    "q4",
    "q5",
    "q6",
    "q_sdm_m",
    "target_x_m",
    "target_y_m",
    "target_z_m",
    "tip_x_m",
    "tip_y_m",
    "tip_z_m",
    "model_tip_x_m",
    "model_tip_y_m",
    "model_tip_z_m",
    "tip_error_m",
    "rcm_dist_m",
    "shaft_s_m",
    "step_us",
    "solve_us",
    "status",
    "phase",
    "tip_outside_lesion_m",
)

#: Columns a run in a world (``kinematics.world``) appends to ``FRAME_COLUMNS``: the true distance of
#: the shaft from the true hole center [m], the tip sensor's sample delivered that period (NaN when
#: none) in the sensor's frame [m], whether the shaft touches the hole's wall (0/1), and what
#: corrected the tracked tip (``control.tip_feedback``).
WORLD_COLUMNS = (
    "true_rcm_dist_m",
    "sensor_tip_x_m",
    "sensor_tip_y_m",
    "sensor_tip_z_m",
    "wall_contact",
    "feedback",
)
