"""Study files: TOML, validated where they enter (unknown keys refused, one-line errors).

::

    kind = "reach"                 # or "robustness"
    name = "reach_3mm"             # optional (default: the file's stem)
    seed = 0                       # optional: the robustness cases' seeds derive from it
    [reach]
    holes = "all"                  # or a list of screw-hole names
    insertion_m = [0.03, 0.04]     # straight shaft beyond the hole at docking [m]
    voxel_m = 0.003                # lesion voxel edge [m]
    speed_m_s = 0.005              # the dry run's tip reference speed [m/s]
    hold_s = 0.2                   # how long the tip must hold each voxel [s]
    [reach.controller]             # optional controller overrides (as in scenario files)
    entry_cone_deg = 20
    [robustness]
    scenarios = ["../scenarios/seed_lesion.json", "random"]   # paths relative to this file
    runs = 50
    sensors = ["none"]             # "em", "fbg" once scenarios take worlds
    world = "realistic"            # optional, once scenarios take worlds: a preset or a world table

Paths are relative to the study file. ``"random"`` is the random-scenario set
(``headless.random_scenario``, one per run). A scenario file's own ``"world"`` goes to its runs
unchanged; ``world`` and ``sensors`` make the worlds of the others. ``StudyError`` names the field.
"""

from __future__ import annotations

import difflib
import json
import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from workstation.control import ControllerSettings
from workstation.core import DEFAULT_ANATOMY
from workstation.headless import Scenario, ScenarioError, parse_scenario
from workstation.kinematics import ToolGeometry

#: The tip sensors a robustness study may name (the world's sensor kinds).
SENSORS = ("none", "em", "fbg")
#: The random-scenario set's name in ``robustness.scenarios``.
RANDOM = "random"


class StudyError(ValueError):
    """A study file is unusable; the message names the field."""


def worlds_supported() -> bool:
    """True when scenario files take a ``"world"`` object (the plant's errors and a tip sensor)."""
    return "world" in Scenario.model_fields


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=True)


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


def _settings(overrides: dict[str, Any]) -> ControllerSettings:
    """Default settings with ``overrides``, validated by the scenario schema, which owns them
    (``ScenarioError`` naming the key)."""
    probe = {
        "name": "probe",
        "rate_hz": 125,
        "entry": {"point_m": [0.4, 0.1, 0.1], "axis": [0, 0, -1], "insertion_m": 0.04},
        "path_m": [[0.4, 0.1, 0.0], [0.4, 0.11, 0.0]],
        "speed_m_s": 1e-6,
        "controller": overrides,
    }
    return parse_scenario(probe).controller_settings()


class ReachSpec(_Strict):
    """Which entries to plan and how finely (see the module docstring)."""

    holes: Literal["all"] | list[str] = "all"
    insertion_m: list[float] = Field(min_length=1, max_length=20)
    voxel_m: float = Field(ge=0.0005, le=0.01)
    speed_m_s: float = Field(default=0.005, gt=0, le=0.018)
    hold_s: float = Field(default=0.2, ge=0, le=5)
    tolerance_m: float = Field(default=1e-4, gt=0, le=0.002)
    lag_limit_m: float = Field(default=5e-4, gt=0, le=0.005)
    chunk_voxels: int = Field(default=48, ge=1, le=100_000)
    controller: dict[str, Any] = Field(default_factory=dict)

    @field_validator("voxel_m", "speed_m_s", "hold_s", "tolerance_m", "lag_limit_m")
    @classmethod
    def _scalar_finite(cls, v: float) -> float:
        return _finite(v)

    @field_validator("insertion_m")
    @classmethod
    def _insertions(cls, v: list[float]) -> list[float]:
        tool = ToolGeometry()
        lo, hi = tool.shaft_margin_m, tool.shaft_len_m - tool.shaft_margin_m
        for x in v:
            if not (math.isfinite(x) and lo <= x <= hi):
                raise ValueError(f"{x} m is outside the straight shaft's usable range [{lo:.3f}, {hi:.3f}] m")
        if len(set(v)) != len(v):
            raise ValueError(f"lists a depth twice: {v}")
        return v

    @field_validator("holes")
    @classmethod
    def _holes(cls, v: Literal["all"] | list[str]) -> Literal["all"] | list[str]:
        if isinstance(v, str):
            return v
        names = [h.name for h in DEFAULT_ANATOMY.holes()]
        if not v:
            raise ValueError(f'must name at least one hole (have {names}) or be "all"')
        for name in v:
            if name not in names:
                guess = difflib.get_close_matches(name, names, n=1)
                hint = f" (did you mean {guess[0]!r}?)" if guess else ""
                raise ValueError(f"no screw hole named {name!r}{hint}; have {names}")
        if len(set(v)) != len(v):
            raise ValueError(f"lists a hole twice: {v}")
        return v

    @field_validator("controller")
    @classmethod
    def _controller(cls, v: dict[str, Any]) -> dict[str, Any]:
        try:
            _settings(v)
        except ScenarioError as exc:
            raise ValueError(str(exc).removeprefix("controller.")) from None
        return v

    @model_validator(mode="after")
    def _speed_within_limit(self) -> ReachSpec:
        top = self.settings().reference_speed_max_m_s
        if self.speed_m_s > top:
            raise ValueError(f"speed_m_s: {self.speed_m_s} m/s exceeds {top:.4g} m/s, 90 % of the tip speed limit")
        return self

    def settings(self) -> ControllerSettings:
        """The controller's settings with this study's overrides."""
        return _settings(self.controller)

    def hole_names(self) -> list[str]:
        """The holes to plan, in the anatomy's order."""
        names = [h.name for h in DEFAULT_ANATOMY.holes()]
        return names if self.holes == "all" else [n for n in names if n in self.holes]


class RobustnessSpec(_Strict):
    """Which runs to make (see the module docstring)."""

    scenarios: list[str] = Field(min_length=1, max_length=1000)
    runs: int = Field(default=1, ge=1, le=1_000_000)
    sensors: list[str] = Field(default_factory=lambda: ["none"], min_length=1)
    world: str | dict[str, Any] | None = None

    @field_validator("sensors")
    @classmethod
    def _sensors(cls, v: list[str]) -> list[str]:
        for s in v:
            if s not in SENSORS:
                raise ValueError(f"unknown sensor {s!r} (have {list(SENSORS)})")
            if s != "none" and not worlds_supported():
                raise ValueError(f'sensor {s!r} needs scenario worlds, which this build does not have (use ["none"])')
        if len(set(v)) != len(v):
            raise ValueError(f"lists a sensor twice: {v}")
        return v

    @field_validator("world")
    @classmethod
    def _world(cls, v: str | dict[str, Any] | None) -> str | dict[str, Any] | None:
        if v is not None and not worlds_supported():
            raise ValueError("needs scenario worlds, which this build does not have")
        if isinstance(v, dict) and "seed" in v:
            raise ValueError("seed: each run's world seed derives from the study's seed (set seed at the top)")
        return v

    def varies_runs(self) -> bool:
        """True when the runs of one scenario file meet different worlds (a world or a sensor per run)."""
        return self.world is not None or set(self.sensors) != {"none"}


class Study(_Strict):
    """A validated study file."""

    kind: Literal["reach", "robustness"]
    name: str = Field(default="", max_length=100)
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    reach: ReachSpec | None = None
    robustness: RobustnessSpec | None = None
    #: The study file's folder (relative scenario paths start there); set by ``load_study``.
    base_dir: str = "."

    @model_validator(mode="after")
    def _has_its_table(self) -> Study:
        if self.kind == "reach" and self.reach is None:
            raise ValueError('kind = "reach" needs a [reach] table')
        if self.kind == "robustness" and self.robustness is None:
            raise ValueError('kind = "robustness" needs a [robustness] table')
        return self

    def scenario_sources(self) -> list[tuple[str, dict[str, Any] | None]]:
        """``(label, scenario dict)`` per ``robustness.scenarios`` entry (None: the random set),
        read and validated here, on the driver: the dicts travel with the tasks."""
        assert self.robustness is not None
        out: list[tuple[str, dict[str, Any] | None]] = []
        for i, src in enumerate(self.robustness.scenarios):
            if src == RANDOM:
                out.append((RANDOM, None))
                continue
            path = Path(src) if Path(src).is_absolute() else Path(self.base_dir) / src
            where = f"robustness.scenarios[{i}]"
            try:
                data = json.loads(path.read_text())
                parse_scenario(data)
            except FileNotFoundError:
                raise StudyError(f"{where}: scenario file not found: {path}") from None
            except OSError as exc:
                raise StudyError(f"{where}: cannot read {path}: {exc.strerror}") from None
            except json.JSONDecodeError as exc:
                raise StudyError(f"{where}: {path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
            except ScenarioError as exc:
                raise StudyError(f"{where}: {path}: {exc}") from None
            if data.get("snake_model") is not None:
                raise StudyError(
                    f"{where}: {path}: names a snake_model, which a study does not load (every case runs the "
                    "controller with the shipped model); drop it from the scenario for the study"
                )
            runs = self.robustness.runs
            if runs > 1 and "world" in data:
                raise StudyError(
                    f"robustness.runs: the {runs} runs of {src} would all be the same: its own world goes to "
                    "every run unchanged; use runs = 1 for it, or drop its world for the study's robustness.world"
                )
            if runs > 1 and not self.robustness.varies_runs():
                raise StudyError(
                    f"robustness.runs: the {runs} runs of {src} would all be the same: a scenario "
                    "file varies per run only through a world (robustness.world); use runs = 1 for it, or the "
                    f'"{RANDOM}" scenario set'
                )
            out.append((str(data["name"]), data))
        return out


def _format(exc: ValidationError) -> str:
    """One line naming the first bad field (an unknown one first, with a guess at what it misspells)."""
    errors = exc.errors()
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    err = extra[0] if extra else errors[0]
    loc = ".".join(str(x) for x in err["loc"] if not str(x).startswith(("function-", "literal[")))
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        known: dict[tuple[Any, ...], list[str]] = {
            (): list(Study.model_fields),
            ("reach",): list(ReachSpec.model_fields),
            ("robustness",): list(RobustnessSpec.model_fields),
        }
        guess = difflib.get_close_matches(str(err["loc"][-1]), known.get(tuple(err["loc"][:-1]), []), n=1)
        msg = "unknown field" + (f" (did you mean {guess[0]!r}?)" if guess else "")
    elif err["type"] == "missing":
        msg = "missing required field"
    return f"{loc or '(top level)'}: {msg}"


def parse_study(data: dict[str, Any], base_dir: str | Path = ".") -> Study:
    """Validate a decoded TOML table; raises ``StudyError`` naming the first bad field."""
    if "base_dir" in data:
        raise StudyError("base_dir: unknown field")
    try:
        study = Study.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as exc:
        raise StudyError(_format(exc)) from None
    if study.kind == "robustness":
        study.scenario_sources()  # the files exist and are valid scenarios
    return study


def load_study(path: str | Path) -> Study:
    """Read and validate a study file (``StudyError`` with one line otherwise)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise StudyError(f"study file not found: {p}") from None
    except OSError as exc:
        raise StudyError(f"cannot read study {p}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{p}: not valid TOML ({exc})") from None
    study = parse_study(data, p.resolve().parent)
    if not study.name:
        study = study.model_copy(update={"name": p.stem})
    return study
