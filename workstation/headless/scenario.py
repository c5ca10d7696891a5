"""Scenario files: a docking entry and a tip path, validated where they enter.

A scenario is JSON (world frame = UR5 base, SI units)::

    {"name": "seed_lesion", "rate_hz": 125,
     "entry": {"point_m": [x, y, z], "axis": [ax, ay, az], "insertion_m": 0.04},
     "path_m": [[x, y, z], ...], "speed_m_s": 0.005, "closed": true,
     "description": "...", "controller": {"eps_m": 0.001, "polygon_sides": 16, ...}}

``entry.axis`` points into the body (it is normalized on load). Unknown or misspelt fields,
NaN/∞, a zero axis, a bad shape or a value out of range are rejected with one line naming the
field (``ScenarioError``).
"""

from __future__ import annotations

import difflib
import json
import math
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from workstation.control import ControllerError, ControllerSettings
from workstation.core import LesionPath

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
    insertion_m: float = Field(gt=0, le=0.2)

    @field_validator("point_m", "axis")
    @classmethod
    def _vec_finite(cls, v: list[float]) -> list[float]:
        for x in v:
            _finite(x)
        return v

    @field_validator("insertion_m")
    @classmethod
    def _ins_finite(cls, v: float) -> float:
        return _finite(v)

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


class Scenario(_Strict):
    name: str = Field(min_length=1, max_length=100)
    description: str = ""
    rate_hz: float = Field(ge=10, le=1000)
    entry: Entry
    path_m: list[Vec3] = Field(min_length=2, max_length=100_000)
    speed_m_s: float = Field(gt=0, le=0.05)
    closed: bool = False
    controller: ControllerOverrides = Field(default_factory=ControllerOverrides)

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

    def controller_settings(self) -> ControllerSettings:
        """Default settings with this scenario's overrides; errors name the field."""
        overrides = {k: v for k, v in self.controller.model_dump().items() if v is not None}
        for key in ("weights", "joint_speed_max_rad_s"):
            if key in overrides:
                overrides[key] = tuple(overrides[key])
        try:
            settings = ControllerSettings(**overrides)
        except ControllerError as exc:
            raise ScenarioError(str(exc)) from None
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


def parse_scenario(data: Any) -> Scenario:
    """Validate a decoded JSON object; raises ``ScenarioError`` naming the first bad field."""
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format(exc)) from None
    sc.controller_settings()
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
    return parse_scenario(data)
