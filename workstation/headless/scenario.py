"""Scenario files: a docking entry and a tip path, validated where they enter.

A scenario is JSON (world frame = UR5 base, SI units)::

    {"name": "seed_lesion", "rate_hz": 125,
     "entry": {"point_m": [x, y, z], "axis": [ax, ay, az], "insertion_m": 0.04},
     "path_m": [[x, y, z], ...], "speed_m_s": 0.005, "closed": true,
     "description": "...", "controller": {"eps_m": 0.001, "polygon_sides": 16, ...}}

``entry.axis`` points into the body (it is normalized on load); ``entry.uncertainty_m`` (optional)
is the registration uncertainty the controller is told: it keeps the shaft within ε − that. In a
world run, docking pivots the shaft in the hole through ``entry.pivot_poses`` poses (default 8;
0: none) tilted ``entry.pivot_tilt_deg`` (default 30°) and calibrates the pivot point. An
optional ``"world"`` (an object, or ``"realistic"``; ``docs/world.md``) runs the scenario against a
plant with the errors of a physical system; ``"snake_model"`` names a model file the controller
uses (relative to the scenario file). Unknown or misspelt fields, NaN/∞, a zero axis, a bad shape
or a value out of range are rejected with one line naming the field (``ScenarioError``).

Optional anatomy and fixtures (docs/fixtures.md): ``"lesion": {"mesh": "lesion.stl"}`` (STL / PLY
/ OBJ in metres, world frame; absolute or relative to the scenario file) or ``{"ellipsoid":
{"center_m", "semi_axes_m", "rotation_deg"}}`` (the axes turned about world x, then y, then z;
default: the anatomy's lesion), ``"pelvis": {"mesh": ...}`` (display), and ``"fixtures":
{"tip_in_lesion": {"margin_m"}, "body_in_lesion": {"margin_m", "channel_radius_m",
"channel_half_angle_deg"}, "planes":
[{"point_m", "normal", "margin_m"}]}`` (a plane's normal points to the allowed side).
"""

from __future__ import annotations

import difflib
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from workstation.control import (
    BodySpec,
    ControllerError,
    ControllerSettings,
    FeedbackError,
    FeedbackSettings,
    FixtureError,
    FixtureSpec,
    PlaneSpec,
)
from workstation.core import DEFAULT_ANATOMY, ClosedSurface, LesionPath, anatomy_lesion, ellipsoid_surface
from workstation.kinematics import world as world_model
from workstation.kinematics.snake_world import SnakeErrors

#: The shipped lesion scenario (the 2014 report's experiment on the default anatomy).
SEED_SCENARIO = Path(__file__).resolve().parents[2] / "assets" / "scenarios" / "seed_lesion.json"


class ScenarioError(ValueError):
    """A scenario file is unusable; the message names the field."""


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=True)


class Entry(_Strict):
    """A screw hole: its center (the RCM point), axis into the body, and the docking depth."""

    point_m: Vec3
    axis: Vec3
    # ≤ 0: the snake partly outside the hole (needs controller.rcm_on_snake_m ≥ −insertion_m).
    insertion_m: float = Field(gt=-0.025, le=0.2)
    uncertainty_m: float = Field(default=0.0, ge=0, le=0.005)
    # World runs: the poses the shaft is pivoted through in the hole at docking (0: no calibration).
    pivot_poses: int = Field(default=8, ge=0, le=24)
    pivot_tilt_deg: float = Field(default=30.0, ge=5.0, le=40.0)

    @field_validator("point_m", "axis")
    @classmethod
    def _vec_finite(cls, v: list[float]) -> list[float]:
        for x in v:
            _finite(x)
        return v

    @field_validator("insertion_m", "uncertainty_m", "pivot_tilt_deg")
    @classmethod
    def _ins_finite(cls, v: float) -> float:
        return _finite(v)

    @field_validator("pivot_poses")
    @classmethod
    def _pivot_count(cls, v: int) -> int:
        if 0 < v < 3:
            raise ValueError("must be 0 (no pivot calibration) or at least 3 (tilts in two directions)")
        return v

    @field_validator("axis")
    @classmethod
    def _axis_nonzero(cls, v: list[float]) -> list[float]:
        n = math.sqrt(sum(x * x for x in v))
        if n < 1e-9:
            raise ValueError("must not be the zero vector")
        return [x / n for x in v]


class ControllerOverrides(_Strict):
    """Optional controller settings (see ``ControllerSettings``)."""

    eps_m: float | None = None
    polygon_sides: int | None = None
    weights: list[float] | None = None
    relinearizations: int | None = None
    tip_speed_max_m_s: float | None = None
    cable_speed_max_m_s: float | None = None
    entry_cone_deg: float | None = None
    rcm_centering_weight: float | None = None
    posture_weight: float | None = None
    cable_preferred_m: float | None = None
    posture_gain_per_s: float | None = None
    posture_speed_max_m_s: float | None = None
    joint_speed_max_rad_s: list[float] | None = None
    rcm_on_snake_m: float | None = None
    feedback: FeedbackOverrides | None = None


class SnakeWorld(_Strict):
    """``world.snake``: the cable's hysteresis and backlash [m], the tube's stiffness scale."""

    hysteresis_m: float = Field(default=0.0, ge=0, le=0.005)
    backlash_m: float = Field(default=0.0, ge=0, le=0.005)
    stiffness_scale: float = Field(default=1.0, ge=0.5, le=2.0)


class ArmWorld(_Strict):
    """``world.arm``: servo lag [s], encoder noise [rad], DH errors (1 σ) [m, rad]."""

    lag_s: float = Field(default=0.0, ge=0, le=0.2)
    joint_noise_rad: float = Field(default=0.0, ge=0, le=1e-3)
    dh_error_m: float = Field(default=0.0, ge=0, le=5e-3)
    dh_error_rad: float = Field(default=0.0, ge=0, le=0.02)


class RigidWorld(_Strict):
    """``world.tool_mount`` / ``world.registration``: offset [m] and rotation vector [deg]."""

    offset_m: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    rotation_deg: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])


class SensorWorld(_Strict):
    """``world.sensor``: none, fbg (snake base frame) or em (anatomy frame); noise, rate, latency."""

    kind: Literal["none", "fbg", "em"] = "none"
    noise_m: float = Field(default=0.0, ge=0, le=0.005)
    rate_hz: float = Field(default=40.0, ge=1, le=1000)
    latency_s: float = Field(default=0.0, ge=0, le=0.5)
    outlier_rate: float = Field(default=0.0, ge=0, le=0.5)
    stop_s: float | None = Field(default=None, ge=0)


class WorldFile(_Strict):
    """``"world"``: every error of the plant (``kinematics.world.WorldSpec``). With ``preset``, the
    preset's sections, each section given here replacing the preset's."""

    preset: Literal["realistic"] | None = None
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1)
    snake: SnakeWorld | None = None
    arm: ArmWorld | None = None
    tool_mount: RigidWorld | None = None
    registration: RigidWorld | None = None
    sensor: SensorWorld | None = None

    def spec(self) -> world_model.WorldSpec:
        """The world this object describes."""
        base = world_model.PRESETS[self.preset] if self.preset else world_model.WorldSpec()

        def rigid(r: RigidWorld | None, default: world_model.RigidError) -> world_model.RigidError:
            if r is None:
                return default
            return world_model.RigidError(tuple(r.offset_m), tuple(r.rotation_deg))  # type: ignore[arg-type]

        return world_model.WorldSpec(
            seed=base.seed if self.seed is None else self.seed,
            snake=base.snake if self.snake is None else SnakeErrors(**self.snake.model_dump()),
            arm=base.arm if self.arm is None else world_model.ArmErrors(**self.arm.model_dump()),
            tool_mount=rigid(self.tool_mount, base.tool_mount),
            registration=rigid(self.registration, base.registration),
            sensor=base.sensor if self.sensor is None else world_model.SensorSpec(**self.sensor.model_dump()),
            name=self._name(),
        )

    def _name(self) -> str:
        changed = [
            k for k in ("seed", "snake", "arm", "tool_mount", "registration", "sensor") if getattr(self, k) is not None
        ]
        if self.preset is None:
            return "custom"
        return self.preset + (f" ({', '.join(changed)} changed)" if changed else "")


def parse_world(data: Any) -> world_model.WorldSpec:
    """A ``"world"`` value (a preset's name or an object) as a ``WorldSpec``; ``ScenarioError`` names the field."""
    if isinstance(data, str):
        if data not in world_model.PRESETS:
            raise ScenarioError(f"world: unknown preset {data!r} (presets: {', '.join(world_model.PRESETS)})")
        return world_model.PRESETS[data]
    try:
        wf = WorldFile.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError("world." + _format(exc)) from None
    try:
        return wf.spec()
    except ValueError as exc:
        raise ScenarioError(f"world: {exc}") from None


def load_world(path_or_preset: str | Path) -> world_model.WorldSpec:
    """``serve --world`` / ``characterize --world``: a preset's name, or a JSON file holding a world
    object (or a scenario with one)."""
    if str(path_or_preset) in world_model.PRESETS:
        return world_model.PRESETS[str(path_or_preset)]
    p = Path(path_or_preset)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"world file not found: {p} (or a preset: {', '.join(world_model.PRESETS)})") from None
    except OSError as exc:
        raise ScenarioError(f"cannot read world file {p}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    if isinstance(data, dict) and "world" in data and "path_m" in data:
        data = data["world"]
    return parse_world(data)


class FeedbackOverrides(_Strict):
    """Optional tip-feedback settings (see ``control.FeedbackSettings``)."""

    time_constant_s: list[float] | None = None
    model_time_constant_s: list[float] | None = None
    gate_m: float | None = None
    reacquire_after: int | None = None
    acquire_samples: int | None = None
    timeout_s: float | None = None
    fallback_speed_m_s: float | None = None
    offset_max_m: float | None = None
    offset_speed_max_m_s: float | None = None


ControllerOverrides.model_rebuild()


def _vec_finite(v: list[float]) -> list[float]:
    for x in v:
        _finite(x)
    return v


class EllipsoidIn(_Strict):
    """An ellipsoidal lesion: center, semi-axes along its own x, y, z, turned about world x, y, z [deg]."""

    center_m: Vec3
    semi_axes_m: Vec3
    rotation_deg: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    _fin = field_validator("center_m", "semi_axes_m", "rotation_deg")(_vec_finite)

    @field_validator("semi_axes_m")
    @classmethod
    def _axes(cls, v: list[float]) -> list[float]:
        if not all(0.001 <= x <= 0.075 for x in v):
            raise ValueError("semi-axes must be in [0.001, 0.075] m")
        return v

    def surface(self) -> ClosedSurface:
        rx, ry, rz = (math.radians(a) for a in self.rotation_deg)
        cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
        Rx = np.array(((1, 0, 0), (0, cx, -sx), (0, sx, cx)))
        Ry = np.array(((cy, 0, sy), (0, 1, 0), (-sy, 0, cy)))
        Rz = np.array(((cz, -sz, 0), (sz, cz, 0), (0, 0, 1)))
        return ellipsoid_surface(np.array(self.center_m), Rz @ Ry @ Rx, np.array(self.semi_axes_m))


class LesionIn(_Strict):
    """The lesion: a mesh file or an ellipsoid (exactly one)."""

    mesh: str | None = Field(default=None, min_length=1)
    ellipsoid: EllipsoidIn | None = None

    @model_validator(mode="after")
    def _one(self) -> LesionIn:
        if (self.mesh is None) == (self.ellipsoid is None):
            raise ValueError("give either 'mesh' or 'ellipsoid'")
        return self


class PelvisIn(_Strict):
    """The pelvis (bone) mesh, for display."""

    mesh: str = Field(min_length=1)


class TipFixtureIn(_Strict):
    margin_m: float = Field(default=0.0, ge=0, le=0.005)


class BodyFixtureIn(_Strict):
    margin_m: float = Field(default=0.0, ge=0, le=0.005)
    channel_radius_m: float = Field(default=0.004, gt=0, le=0.02)
    channel_half_angle_deg: float = Field(default=10.0, ge=0, le=45)


class PlaneIn(_Strict):
    point_m: Vec3
    normal: Vec3
    margin_m: float = Field(default=0.0, ge=0, le=0.005)

    _fin = field_validator("point_m", "normal")(_vec_finite)


class FixturesIn(_Strict):
    """The virtual fixtures on at the start (``control.fixtures.FixtureSpec``)."""

    tip_in_lesion: TipFixtureIn | None = None
    body_in_lesion: BodyFixtureIn | None = None
    planes: list[PlaneIn] = Field(default_factory=list, max_length=8)

    def spec(self) -> FixtureSpec:
        try:
            return FixtureSpec(
                tip_in_lesion_m=None if self.tip_in_lesion is None else self.tip_in_lesion.margin_m,
                body_in_lesion=(
                    None
                    if self.body_in_lesion is None
                    else BodySpec(
                        self.body_in_lesion.margin_m,
                        self.body_in_lesion.channel_radius_m,
                        self.body_in_lesion.channel_half_angle_deg,
                    )
                ),
                planes=tuple(PlaneSpec(tuple(p.point_m), tuple(p.normal), p.margin_m) for p in self.planes),  # type: ignore[arg-type]
            )
        except FixtureError as exc:
            raise ScenarioError(f"fixtures.{exc}") from None


class _AnatomyKeys(_Strict):
    """The lesion, pelvis and fixtures keys (a scenario's, or an ``--anatomy`` file's)."""

    lesion: LesionIn | None = None
    pelvis: PelvisIn | None = None
    fixtures: FixturesIn | None = None
    _base_dir: Path | None = PrivateAttr(default=None)
    _surfaces: dict[str, ClosedSurface | None] = PrivateAttr(default_factory=dict)

    def _mesh(self, key: str, rel: str, max_extent_m: float) -> ClosedSurface:
        from workstation.headless.anatomy_files import AnatomyFileError, load_mesh

        path = Path(rel)
        if not path.is_absolute() and self._base_dir is not None:
            path = self._base_dir / path
        try:
            return load_mesh(path, f"{key}.mesh", max_extent_m)
        except AnatomyFileError as exc:
            raise ScenarioError(str(exc)) from None

    def lesion_surface(self) -> ClosedSurface:
        """The lesion (default: the anatomy's ellipsoid), loaded once."""
        if "lesion" not in self._surfaces:
            les = self.lesion
            if les is None:
                surf = anatomy_lesion()
            elif les.ellipsoid is not None:
                surf = les.ellipsoid.surface()
            else:
                assert les.mesh is not None
                surf = self._mesh("lesion", les.mesh, 0.15)
            self._surfaces["lesion"] = surf
        out = self._surfaces["lesion"]
        assert out is not None
        return out

    def pelvis_surface(self) -> ClosedSurface | None:
        """The pelvis mesh, or None; loaded once."""
        if "pelvis" not in self._surfaces:
            self._surfaces["pelvis"] = None if self.pelvis is None else self._mesh("pelvis", self.pelvis.mesh, 0.4)
        return self._surfaces["pelvis"]

    def fixture_spec(self) -> FixtureSpec:
        """The fixtures on at the start (none by default)."""
        return FixtureSpec() if self.fixtures is None else self.fixtures.spec()

    def load_files(self) -> None:
        """Read and check the mesh files now (a bad one is refused before anything runs)."""
        self.lesion_surface()
        self.pelvis_surface()
        self.fixture_spec()


class AnatomyIn(_AnatomyKeys):
    """An ``--anatomy`` JSON file: only the lesion, pelvis and fixtures keys."""

    @classmethod
    def parse(cls, data: Any, base_dir: Path | None) -> AnatomyIn:
        try:
            out = cls.model_validate(data)
        except ValidationError as exc:
            raise ScenarioError(_format(exc)) from None
        out._base_dir = base_dir
        out.load_files()
        return out


class Scenario(_AnatomyKeys):
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    rate_hz: float = Field(ge=10, le=1000)
    entry: Entry
    path_m: list[Vec3] = Field(min_length=2, max_length=100_000)
    speed_m_s: float = Field(gt=0, le=0.05)
    closed: bool = False
    controller: ControllerOverrides = Field(default_factory=ControllerOverrides)
    world: dict[str, Any] | str | None = None  # validated by ``world_spec`` (``WorldFile``)
    snake_model: str | None = None

    @field_validator("rate_hz", "speed_m_s")
    @classmethod
    def _scalar_finite(cls, v: float) -> float:
        return _finite(v)

    @field_validator("path_m")
    @classmethod
    def _path_finite(cls, v: list[list[float]]) -> list[list[float]]:
        for i, p in enumerate(v):
            for x in p:
                if not math.isfinite(x):
                    raise ValueError(f"point {i} {p} is not finite")
        return v

    def path_array(self) -> np.ndarray:
        """The path [m]. Shape (N, 3)."""
        return np.asarray(self.path_m, dtype=float)

    def lesion_path(self) -> LesionPath:
        """The path as the workstation runs it, through this scenario's entry."""
        e = self.entry.point_m
        return LesionPath((float(e[0]), float(e[1]), float(e[2])), self.path_array(), self.speed_m_s, self.closed)

    def snake_model_path(self) -> Path | None:
        """The ``snake_model`` file (relative to the scenario file's folder), or None."""
        if self.snake_model is None:
            return None
        p = Path(self.snake_model)
        return p if p.is_absolute() or self._base_dir is None else self._base_dir / p

    def world_spec(self) -> world_model.WorldSpec | None:
        """The plant's world (None: the nominal plant, no world)."""
        return None if self.world is None else parse_world(self.world)

    def cup_center_m(self) -> np.ndarray:
        """The believed cup center [m]: the entry lies on the cup's mid-shell sphere along its axis
        (``core.anatomy``), so ``c = r − (R_outer − t/2) n``. Shape (3,)."""
        a = DEFAULT_ANATOMY
        r_mid = a.cup_outer_diameter_m / 2 - a.cup_thickness_m / 2
        return np.asarray(self.entry.point_m) - r_mid * np.asarray(self.entry.axis)

    def feedback_settings(self) -> FeedbackSettings:
        """Default tip-feedback settings with this scenario's ``controller.feedback`` overrides."""
        fb = self.controller.feedback
        overrides = {} if fb is None else {k: v for k, v in fb.model_dump().items() if v is not None}
        for key in ("time_constant_s", "model_time_constant_s"):
            if key in overrides:
                overrides[key] = tuple(overrides[key])
        try:
            return FeedbackSettings(**overrides)
        except FeedbackError as exc:
            raise ScenarioError(f"controller.{exc}") from None

    def controller_settings(self) -> ControllerSettings:
        """Default settings with this scenario's overrides (ε less ``entry.uncertainty_m``); errors name the field."""
        overrides = {k: v for k, v in self.controller.model_dump().items() if v is not None and k != "feedback"}
        for key in ("weights", "joint_speed_max_rad_s"):
            if key in overrides:
                overrides[key] = tuple(overrides[key])
        u = self.entry.uncertainty_m
        if u > 0:
            eps = overrides.get("eps_m", ControllerSettings().eps_m)
            if u >= eps - 1e-5:
                raise ScenarioError(
                    f"entry.uncertainty_m: {u} m leaves no RCM tolerance (ε = {eps} m; the controller keeps ε − it)"
                )
            overrides["eps_m"] = eps - u
        try:
            settings = ControllerSettings(**overrides)
        except ControllerError as exc:
            raise ScenarioError(str(exc)) from None
        ins = self.entry.insertion_m
        if ins <= 0 and settings.rcm_on_snake_m == 0:
            raise ScenarioError(
                f"entry.insertion_m: must be > 0, got {ins} (the snake partly outside the hole needs "
                "controller.rcm_on_snake_m)"
            )
        if ins < -settings.rcm_on_snake_m:
            raise ScenarioError(
                f"entry.insertion_m: {ins} m puts {-ins * 1e3:.1f} mm of the snake outside the hole, more than "
                f"controller.rcm_on_snake_m = {settings.rcm_on_snake_m} m"
            )
        if self.speed_m_s > settings.reference_speed_max_m_s:
            raise ScenarioError(
                f"speed_m_s: {self.speed_m_s} m/s exceeds {settings.reference_speed_max_m_s:.4g} m/s, 90 % of the "
                f"tip speed limit {settings.tip_speed_max_m_s} m/s (controller.tip_speed_max_m_s)"
            )
        return settings


def _format(exc: ValidationError) -> str:
    """One line naming the first bad field; an unknown field is reported before a missing one,
    with the missing sibling it probably misspells."""
    errors = exc.errors()
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    err = extra[0] if extra else errors[0]
    loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        missing = [
            str(e["loc"][-1])
            for e in errors
            if e["type"] == "missing" and tuple(e["loc"][:-1]) == tuple(err["loc"][:-1])
        ]
        guess = difflib.get_close_matches(str(err["loc"][-1]), missing, n=1)
        msg = "unknown field" + (f" (did you mean {guess[0]!r}?)" if guess else " (misspelt?)")
    elif err["type"] == "missing":
        msg = "missing required field"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {msg}{more}"


def parse_scenario(data: Any, base_dir: Path | None = None) -> Scenario:
    """Validate a decoded JSON object (mesh paths relative to ``base_dir``, default the working
    directory) and read its mesh files; raises ``ScenarioError`` naming the first bad field."""
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format(exc)) from None
    sc.controller_settings()
    sc._base_dir = base_dir
    sc.load_files()
    sc.feedback_settings()
    sc.world_spec()
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ScenarioError(f"scenario file not found: {p}") from None
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario {p}: {exc.strerror}") from None
    try:
        # NaN / Infinity literals are accepted by the decoder and rejected by the validators.
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    return parse_scenario(data, p.resolve().parent)
