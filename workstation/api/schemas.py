"""Pydantic models of the REST/WebSocket API (``/api/v1``), world frame, SI units.

Every request model forbids unknown fields and non-finite numbers (NaN, ±∞ → 422 naming the
field); the bounds here are the static ones (those of ``ControllerSettings``); the ones that
depend on the running state (the reachable workspace of the current entry, the tip speed
limit in force) are checked by the routes. ``StateOut``, the state's JSON shape shared with the
recordings, is derived from ``Snapshot`` in ``core.state_schema`` and re-exported here.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from workstation.core import StateOut

__all__ = ["LiveStateOut", "StateOut"]  # the state's JSON shape, derived from ``Snapshot`` (core.state_schema)

#: What ``LiveStateOut.coverage`` means (the API's and the recordings' field doc).
COVERAGE_DOC = (
    "share of the lesion's voxels the tool has swept, 0..1 (GET /api/v1/coverage; what the tip did "
    "reach, not the reach plan's coverage of what it can reach)"
)
#: ``GET /state`` and the stream: the snapshot (``StateOut``) and the lesion's coverage, which the
#: serving process tracks beside the loop (``service.CoverageTracker``).
LiveStateOut: type[BaseModel] = create_model(
    "LiveStateOut", __base__=StateOut, coverage=(float, Field(ge=0.0, le=1.0, description=COVERAGE_DOC))
)
LiveStateOut.__doc__ = "The control loop's latest snapshot (``StateOut``) and the lesion's coverage."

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


class PathStatus(_Out):
    """Progress of a posted path.

    ``state``: ``waiting`` (posted while motion is disabled: it starts when the holder enables
    motion), ``approaching`` (moving to its first point), ``running``, ``done`` (ran to
    its end; the tip holds there), ``stopped`` (cancelled, replaced by another target or path,
    or stopped by disable / e-stop / release: the tip holds where it was).
    """

    id: int = Field(description="path id")
    index: int = Field(description="segment being followed: 0 = points_m[0] → points_m[1]")
    fraction: float = Field(ge=0.0, le=1.0, description="fraction of the path's length done")
    state: Literal["waiting", "approaching", "running", "done", "stopped"]
    length_m: float = Field(description="path length [m] (with the closing segment if closed)")
    speed_m_s: float = Field(description="tip speed along the path [m/s]")


class ControlOut(_Out):
    """The control lease."""

    lease_id: str | None = Field(
        description="your lease's id while you hold it (send it as X-Lease-Id with every command); "
        "null otherwise. Never shown to other clients"
    )
    holder: str | None = Field(description="who holds the lease now")
    client_id: str = Field(description="your id in the service (the holder name while you hold the lease)")
    lease_timeout_s: float = Field(description="a REST holder without commands this long loses the lease [s]")
    deadman_s: float | None = Field(
        description="while motion is enabled, the holder must send a command or POST /control/heartbeat at "
        "least this often, or motion is disabled [s]"
    )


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
    viser_bytes: int = Field(description="size of scene.viser [bytes] (while recording: its spool; 0 without a scene)")
    size_bytes: int = Field(description="mcap_bytes + viser_bytes")
    scene: bool = Field(description="the 3D scene is (being) recorded too")
    started_by: str | None = Field(default=None, description="who started it (a GUI or API client id)")
    error: str = Field(default="", description="what went wrong (empty if nothing)")
    files: list[str] = Field(description="downloadable now: telemetry.mcap, frames.csv, scene.viser, replay.html")
    downloads: dict[str, str] = Field(description="file name → download URL (needs the token: header or ?token=)")
    replay_url: str | None = Field(default=None, description="the replay page (in the browser), if there is a scene")
