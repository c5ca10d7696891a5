"""The state the control loop publishes every period, and the columns of a run's ``frames.csv``.

``Snapshot`` is the one definition of the published state: the shared-memory ring, the API's
``StateOut`` and the recordings' ``/state`` channel are built from its fields.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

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
    """Immutable state of the service after one period (world frame, SI units).

    Attributes:
        seq: period counter (0 = before the first period).
        t_s: time since the loop started [s].
        q: configuration, 6 joints [rad] + cable [m]. Shape (7,).
        tip_m: tip of the physical snake [m], shape (3,): the plant model at the measured ``q``
            (in simulation the plant itself; on hardware an estimate — there is no tip sensor).
        model_tip_m: tip of the fitted model at ``q`` [m]. Shape (3,).
        target_m: the goal the reference is moving toward (posted target or path point) [m].
        reference_m: the rate-limited reference handed to the controller [m]. Shape (3,).
        tip_error_m: ``|tip_m − reference_m|`` [m].
        rcm_m: the RCM point (center of the current screw hole) [m]. Shape (3,).
        entry_axis: the hole's unit axis into the body. Shape (3,).
        rcm_distance_m: distance of the shaft axis from ``rcm_m`` [m].
        eps_m: the RCM tolerance ε [m].
        cable_m: cable displacement ``q_sdm`` [m].
        status: solver status of the last step ("solved", ..., or "none" when not stepping).
        message: why the last step held (empty when it did not).
        solve_us: QP time of the last step [µs].
        step_us: wall time of the last controller step [µs].
        period_s: the last measured loop period [s].
        period_mean_s: mean period over the last second [s].
        period_max_s: largest period over the last second [s].
        rate_hz: nominal loop rate [Hz].
        mode: ``Mode`` value.
        enabled: motion enabled by the operator.
        estop: e-stop latched.
        holder: id of the client holding control, or None.
        hole_index: index of the screw hole the tool is docked in (``Anatomy.holes()``).
        path_progress: fraction of the running path done (0..1; 0 when none).
        tip_speed_m_s: the tip speed limit in force [m/s].
        held_steps: failed (held) steps since start.
        path_id: id of the running path (``run_path``'s return value), 0 when none runs.
        arm_link: the arm driver's link state (``hardware.base.LinkState`` value).
        cable_link: the cable driver's link state.
        fault: why motion cannot run (a link fault, a protective stop, ...); "" when none.
        wall_s: wall-clock time (``time.time()``, Unix epoch) at the start of the period [s].
        hardware: the robot is real (network drivers), not simulated.
    """

    seq: int
    t_s: float
    q: FloatArray
    tip_m: FloatArray
    model_tip_m: FloatArray
    target_m: FloatArray
    reference_m: FloatArray
    tip_error_m: float
    rcm_m: FloatArray
    entry_axis: FloatArray
    rcm_distance_m: float
    eps_m: float
    cable_m: float
    status: str
    message: str
    solve_us: float
    step_us: float
    period_s: float
    period_mean_s: float
    period_max_s: float
    rate_hz: float
    mode: str
    enabled: bool
    estop: bool
    holder: str | None
    hole_index: int
    path_progress: float
    tip_speed_m_s: float
    held_steps: int
    path_id: int = 0
    arm_link: str = "sim"
    cable_link: str = "sim"
    fault: str = ""
    wall_s: float = 0.0
    hardware: bool = False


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
)
