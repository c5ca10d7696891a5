"""Which virtual fixtures are on, validated where they enter, and the constraints they become.

``FixtureSpec`` is the plain description a scenario, the API or the GUI gives (SI units, world
frame); ``build_fixtures`` turns it into the controller's fixture constraints
(``constraints.tip_in_lesion``, ``body_in_lesion``, ``planes``) for one lesion surface and entry.
A plane's normal points to the side the tip must stay on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workstation.control.constraints.base import Fixture
from workstation.control.constraints.body_in_lesion import BodyInLesion
from workstation.control.constraints.planes import Planes
from workstation.control.constraints.tip_in_lesion import TipInLesion
from workstation.core import ClosedSurface, FloatArray
from workstation.kinematics import RobotModel

#: Most planes at once (each is a row of every period's QP).
MAX_PLANES = 8
#: Default radius of the channel from the screw hole to the lesion at the hole [m] (the 8 mm hole's) ...
CHANNEL_RADIUS_M = 0.004
#: ... and its half-angle [deg]: the cone the straight shaft sweeps through the bone.
CHANNEL_HALF_ANGLE_DEG = 10.0


class FixtureError(ValueError):
    """An invalid fixture description; the message names the field."""


def _vec3(name: str, v: tuple[float, ...] | list[float] | FloatArray) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise FixtureError(f"{name}: must be 3 finite numbers, got {v!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _margin(name: str, v: float) -> float:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 0.005):
        raise FixtureError(f"{name}: must be in [0, 0.005] m, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class PlaneSpec:
    """A virtual wall: the tip keeps ``normal · (p − point_m) ≥ margin_m`` (normal: toward the allowed side)."""

    point_m: tuple[float, float, float]
    normal: tuple[float, float, float]
    margin_m: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_m", _vec3("planes.point_m", self.point_m))
        n = np.asarray(_vec3("planes.normal", self.normal))
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise FixtureError("planes.normal: must not be the zero vector")
        object.__setattr__(self, "normal", tuple(float(x) for x in n / norm))
        object.__setattr__(self, "margin_m", _margin("planes.margin_m", self.margin_m))


@dataclass(frozen=True)
class BodySpec:
    """The snake's body in the lesion ∪ the channel by ``margin_m``: the cone the straight shaft sweeps
    from the hole, ``channel_radius_m`` there, widening at ``channel_half_angle_deg``."""

    margin_m: float = 0.0
    channel_radius_m: float = CHANNEL_RADIUS_M
    channel_half_angle_deg: float = CHANNEL_HALF_ANGLE_DEG

    def __post_init__(self) -> None:
        m = _margin("body_in_lesion.margin_m", self.margin_m)
        ch = self.channel_radius_m
        if not (isinstance(ch, (int, float)) and math.isfinite(ch) and m < ch <= 0.02):
            raise FixtureError(f"body_in_lesion.channel_radius_m: must be in (margin_m, 0.02] m, got {ch!r}")
        a = self.channel_half_angle_deg
        if not (isinstance(a, (int, float)) and math.isfinite(a) and 0 <= a <= 45):
            raise FixtureError(f"body_in_lesion.channel_half_angle_deg: must be in [0, 45], got {a!r}")
        object.__setattr__(self, "margin_m", m)
        object.__setattr__(self, "channel_radius_m", float(ch))
        object.__setattr__(self, "channel_half_angle_deg", float(a))


@dataclass(frozen=True)
class FixtureSpec:
    """The fixtures that are on: ``tip_in_lesion_m`` the tip's margin inside the lesion (None: off),
    ``body_in_lesion`` (None: off), and the ``planes``."""

    tip_in_lesion_m: float | None = None
    body_in_lesion: BodySpec | None = None
    planes: tuple[PlaneSpec, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.tip_in_lesion_m is not None:
            object.__setattr__(self, "tip_in_lesion_m", _margin("tip_in_lesion.margin_m", self.tip_in_lesion_m))
        planes = tuple(self.planes)
        if len(planes) > MAX_PLANES:
            raise FixtureError(f"planes: at most {MAX_PLANES}, got {len(planes)}")
        if not all(isinstance(p, PlaneSpec) for p in planes):
            raise FixtureError("planes: each must be a PlaneSpec")
        object.__setattr__(self, "planes", planes)

    @property
    def empty(self) -> bool:
        return self.tip_in_lesion_m is None and self.body_in_lesion is None and not self.planes

    def names(self) -> list[str]:
        """The active fixtures' names, as the status shows them (``planes[0]`` …)."""
        out = ["tip_in_lesion"] if self.tip_in_lesion_m is not None else []
        out += ["body_in_lesion"] if self.body_in_lesion is not None else []
        return out + [f"planes[{i}]" for i in range(len(self.planes))]


NO_FIXTURES = FixtureSpec()


def build_fixtures(
    spec: FixtureSpec,
    model: RobotModel,
    lesion: ClosedSurface | None,
    rcm_m: FloatArray,
    entry_axis: FloatArray,
) -> list[Fixture]:
    """The constraints of ``spec`` (lesion fixtures need ``lesion``)."""
    if (spec.tip_in_lesion_m is not None or spec.body_in_lesion is not None) and lesion is None:
        raise FixtureError("tip_in_lesion / body_in_lesion: there is no lesion surface")
    out: list[Fixture] = []
    if spec.tip_in_lesion_m is not None:
        assert lesion is not None
        out.append(TipInLesion(lesion, spec.tip_in_lesion_m))
    if spec.body_in_lesion is not None:
        assert lesion is not None
        b = spec.body_in_lesion
        out.append(
            BodyInLesion(model, lesion, rcm_m, entry_axis, b.margin_m, b.channel_radius_m, b.channel_half_angle_deg)
        )
    if spec.planes:
        out.append(Planes([(np.array(p.point_m), np.array(p.normal), p.margin_m) for p in spec.planes]))
    return out
