"""Pydantic models of the REST/WebSocket API (``/api/v1``), world frame, SI units.

Every request model forbids unknown fields and non-finite numbers (NaN, ±∞ → 422 naming the
field); the bounds here are the static ones (those of ``ControllerSettings``); the ones that
depend on the running state (the reachable workspace of the current entry, the tip speed
limit in force) are checked by the app. These are the models the recordings will reuse for
their state rows (``StateOut``).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from workstation.core.state import Snapshot

#: Largest magnitude of a coordinate accepted in a request [m] (the UR5 reaches ~0.85 m).
COORD_MAX_M = 10.0
#: Fewest / most waypoints of a path.
PATH_MIN_POINTS = 2
PATH_MAX_POINTS = 10_000

Coordinate = Annotated[float, Field(ge=-COORD_MAX_M, le=COORD_MAX_M, description="[m]")]
Vec3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3, description="x, y, z [m], world frame")]
Vec3Out = Annotated[list[float], Field(min_length=3, max_length=3)]


class _In(BaseModel):
    """Base of request bodies: unknown fields and NaN/∞ rejected; no string-to-number coercion."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ------------------------------------------------------------------------------ requests ------
class TargetIn(_In):
    """A tip target in the world frame; the reference moves toward it at the tip speed limit."""

    position_m: Vec3 = Field(description="tip target x, y, z [m] (world = UR5 base, z up)")


class PathIn(_In):
    """A polyline of tip waypoints, run once: approach the first point, then follow at ``speed_m_s``."""

    points_m: list[Vec3] = Field(
        min_length=PATH_MIN_POINTS,
        max_length=PATH_MAX_POINTS,
        description=f"waypoints x, y, z [m], {PATH_MIN_POINTS}..{PATH_MAX_POINTS} of them",
    )
    speed_m_s: float | None = Field(
        default=None,
        gt=0.0,
        le=0.1,
        description="tip speed along the path [m/s]; ≤ the tip speed limit in force (default: the limit)",
    )
    closed: bool = Field(default=False, description="return from the last waypoint to the first")


class EntryIn(_In):
    """A screw hole to dock into, by index or by name (exactly one)."""

    index: int | None = Field(default=None, ge=0, le=1000, description="index in GET /entries")
    name: str | None = Field(default=None, min_length=1, max_length=64, description="name, e.g. 'hole_1'")

    @model_validator(mode="after")
    def _one_of(self) -> EntryIn:
        if (self.index is None) == (self.name is None):
            raise ValueError("give exactly one of 'index' and 'name'")
        return self


class ConfigPatch(_In):
    """Controller settings to change (omitted fields keep their value); bounds of ``ControllerSettings``."""

    eps_m: float | None = Field(default=None, ge=1e-5, le=5e-3, description="RCM tolerance ε [m]")
    polygon_sides: int | None = Field(default=None, ge=3, le=64, description="sides of the RCM polygon")
    weights: list[Annotated[float, Field(ge=0.0, le=1e3)]] | None = Field(
        default=None,
        min_length=7,
        max_length=7,
        description="diagonal of W: 6 joints [m/rad], then the cable [m/m]; each in [0, 1000]",
    )
    tip_speed_max_m_s: float | None = Field(default=None, gt=0.0, le=0.1, description="tip speed limit [m/s]")
    cable_speed_max_m_s: float | None = Field(default=None, gt=0.0, le=0.05, description="cable speed limit [m/s]")
    entry_cone_deg: float | None = Field(default=None, ge=5.0, le=80.0, description="largest shaft tilt [deg]")
    rcm_centering_weight: float | None = Field(default=None, ge=0.0, le=10.0, description="w_c")
    posture_weight: float | None = Field(default=None, ge=0.0, le=1.0, description="w_p")


# ------------------------------------------------------------------------------ responses -----
class ErrorOut(_Out):
    """Every 4xx body: a short code, a message naming the field (if any) and who holds control (409)."""

    error: str = Field(description="short code: unauthorized, invalid, unreachable, not_holder, conflict, not_found")
    detail: str = Field(description="what was wrong, naming the field")
    field: str | None = Field(default=None, description="the offending field, e.g. 'body.points_m[3]'")
    holder: str | None = Field(default=None, description="who holds the control lease (409)")


class HealthOut(_Out):
    status: Literal["ok"] = "ok"
    api: str = Field(default="v1", description="API version")
    running: bool = Field(description="the control loop thread runs")
    seq: int = Field(description="period counter of the latest snapshot")
    scene_port: int | None = Field(default=None, description="port of the 3D scene (viser), if served")


class TargetOut(_Out):
    """The accepted tip target."""

    position_m: Vec3Out = Field(description="tip target x, y, z [m]")


class StateOut(_Out):
    """The control service's latest snapshot (world frame, SI units; see ``Snapshot``)."""

    seq: int = Field(description="period counter")
    t_s: float = Field(description="time since the loop started [s]")
    q: list[float] = Field(min_length=7, max_length=7, description="6 joints [rad], then the cable [m]")
    tip_m: Vec3Out = Field(description="measured tip (physical snake) [m]")
    model_tip_m: Vec3Out = Field(description="tip of the fitted model at q [m]")
    target_m: Vec3Out = Field(description="goal the reference moves toward [m]")
    reference_m: Vec3Out = Field(description="rate-limited reference [m]")
    tip_error_m: float = Field(description="|tip − reference| [m]")
    rcm_m: Vec3Out = Field(description="RCM point (current screw hole center) [m]")
    entry_axis: Vec3Out = Field(description="unit axis of the hole into the body")
    rcm_distance_m: float = Field(description="shaft axis distance from the RCM point [m]")
    eps_m: float = Field(description="RCM tolerance ε [m]")
    cable_m: float = Field(description="cable displacement q_sdm [m]")
    status: str = Field(description="solver status of the last step ('none' when not stepping)")
    message: str = Field(description="why the last step held (empty if it did not)")
    solve_us: float = Field(description="QP time of the last step [µs]")
    step_us: float = Field(description="controller step wall time [µs]")
    period_s: float = Field(description="last loop period [s]")
    period_mean_s: float = Field(description="mean loop period over the last second [s]")
    period_max_s: float = Field(description="largest loop period over the last second [s]")
    rate_hz: float = Field(description="nominal loop rate [Hz]")
    mode: Literal["disabled", "idle", "tracking", "path", "hold", "estop", "fault"]
    enabled: bool
    estop: bool
    holder: str | None = Field(description="who holds the control lease")
    hole_index: int = Field(description="screw hole docked in (GET /entries)")
    path_id: int = Field(description="running path id (0 = none)")
    path_progress: float = Field(description="fraction of the running path done, 0..1")
    tip_speed_m_s: float = Field(description="tip speed limit in force [m/s]")
    held_steps: int = Field(description="failed (held) steps since start")
    arm_link: str = Field(description="arm link: disconnected, connecting, ready, moving or fault")
    cable_link: str = Field(description="cable drive link: disconnected, connecting, ready, moving or fault")
    fault: str = Field(description="why motion cannot run now (lost link, protective stop, drive fault); '' if none")
    hardware: bool = Field(description="true: the real robot (network drivers); false: simulation")
    wall_s: float = Field(description="wall-clock time of the period (Unix epoch) [s]")

    @classmethod
    def from_snapshot(cls, s: Snapshot) -> StateOut:
        return cls(
            seq=s.seq,
            t_s=s.t_s,
            q=s.q.tolist(),
            tip_m=s.tip_m.tolist(),
            model_tip_m=s.model_tip_m.tolist(),
            target_m=s.target_m.tolist(),
            reference_m=s.reference_m.tolist(),
            tip_error_m=s.tip_error_m,
            rcm_m=s.rcm_m.tolist(),
            entry_axis=s.entry_axis.tolist(),
            rcm_distance_m=s.rcm_distance_m,
            eps_m=s.eps_m,
            cable_m=s.cable_m,
            status=s.status,
            message=s.message,
            solve_us=s.solve_us,
            step_us=s.step_us,
            period_s=s.period_s,
            period_mean_s=s.period_mean_s,
            period_max_s=s.period_max_s,
            rate_hz=s.rate_hz,
            mode=s.mode,  # type: ignore[arg-type]
            enabled=s.enabled,
            estop=s.estop,
            holder=s.holder,
            hole_index=s.hole_index,
            path_id=s.path_id,
            path_progress=s.path_progress,
            tip_speed_m_s=s.tip_speed_m_s,
            held_steps=s.held_steps,
            arm_link=s.arm_link,
            cable_link=s.cable_link,
            fault=s.fault,
            hardware=s.hardware,
            wall_s=s.wall_s,
        )


class PathStatus(_Out):
    """Progress of a posted path.

    ``state``: ``approaching`` (posted, moving to its first point), ``running``, ``done`` (ran to
    its end; the tip holds there), ``stopped`` (cancelled, replaced by another target or path,
    or stopped by disable / e-stop / release: the tip holds where it was).
    """

    id: int = Field(description="path id")
    index: int = Field(description="segment being followed: 0 = points_m[0] → points_m[1]")
    fraction: float = Field(ge=0.0, le=1.0, description="fraction of the path's length done")
    state: Literal["approaching", "running", "done", "stopped"]
    length_m: float = Field(description="path length [m] (with the closing segment if closed)")
    speed_m_s: float = Field(description="tip speed along the path [m/s]")


class ControlOut(_Out):
    """The control lease."""

    holder: str | None = Field(description="who holds the lease now")
    client_id: str = Field(description="your client id (token + X-Client-Id)")
    lease_timeout_s: float = Field(description="a REST holder silent this long loses the lease [s]")


class EntryOut(_Out):
    """A screw hole of the cup (an entry / RCM)."""

    index: int
    name: str
    point_m: Vec3Out = Field(description="hole center = RCM point [m]")
    axis: Vec3Out = Field(description="unit axis into the body")
    latitude_deg: float = Field(description="latitude on the cup [deg]")
    longitude_deg: float = Field(description="longitude on the cup [deg]")
    docked: bool = Field(description="the tool is docked in this hole")


class ConfigOut(_Out):
    """Controller settings in force (SI units)."""

    eps_m: float = Field(description="RCM tolerance ε [m]")
    polygon_sides: int
    weights: list[float] = Field(min_length=7, max_length=7, description="diagonal of W")
    tip_speed_max_m_s: float = Field(description="tip speed limit [m/s]")
    cable_speed_max_m_s: float = Field(description="cable speed limit [m/s]")
    entry_cone_deg: float = Field(description="largest shaft tilt from the entry axis [deg]")
    rcm_centering_weight: float
    posture_weight: float
    joint_speed_max_rad_s: list[float] = Field(min_length=6, max_length=6, description="[rad/s]")
    relinearizations: int


class RecordingOut(_Out):
    """A recording of the workstation: telemetry (MCAP) and, with the scene, a ``.viser`` replay."""

    id: str = Field(description="recording id: its UTC start, YYYYmmdd-HHMMSS[-n]")
    state: Literal["recording", "done", "failed"] = Field(
        description="recording; done; failed (a writer error, or the process ended while recording)"
    )
    started_unix_s: float = Field(description="start [s since the Unix epoch]")
    duration_s: float = Field(description="elapsed (recording) or recorded (done) time [s]")
    frames: int = Field(description="control periods in the telemetry")
    gaps: int = Field(description="control periods the recorder missed (0 unless it fell behind)")
    mcap_bytes: int = Field(description="size of telemetry.mcap [bytes]")
    viser_bytes: int = Field(description="size of scene.viser [bytes] (0 until stopped, or without a scene)")
    size_bytes: int = Field(description="mcap_bytes + viser_bytes")
    scene: bool = Field(description="the 3D scene is (being) recorded too")
    started_by: str | None = Field(default=None, description="who started it (a GUI or API client id)")
    error: str = Field(default="", description="what went wrong (empty if nothing)")
    files: list[str] = Field(description="downloadable now: telemetry.mcap, frames.csv, scene.viser, replay.html")
    downloads: dict[str, str] = Field(description="file name → download URL (needs the token: header or ?token=)")
    replay_url: str | None = Field(default=None, description="the replay page (in the browser), if there is a scene")
