"""Virtual fixture routes: ``GET /fixtures`` (what is on, what binds, the tip's distances), ``PUT`` and
``DELETE /fixtures`` (replace the set, or turn all off), ``POST /fixtures/planes`` (add a wall) and
``DELETE /fixtures/planes/{index}``; changes need the lease (409 naming the holder otherwise).

A plane's ``normal`` points to the side the tip must stay on. Turning a fixture on while the tip is
more than 0.5 mm past its limit is refused (409: move it first); a bad value gets 422 naming it.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path
from pydantic import BaseModel, ConfigDict, Field

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import ApiError, error_responses
from workstation.api.schemas import Vec3, Vec3Out
from workstation.control import BodySpec, FixtureError, FixtureSpec, PlaneSpec

Margin = Annotated[float, Field(ge=0.0, le=0.005, description="[m]")]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class TipInLesionIn(_In):
    """The tip stays inside the lesion wall by ``margin_m``."""

    margin_m: Margin = 0.0


class BodyInLesionIn(_In):
    """The snake's sampled backbone stays in the lesion ∪ the channel the shaft sweeps from the hole."""

    margin_m: Margin = 0.0
    channel_radius_m: float = Field(default=0.004, gt=0.0, le=0.02, description="channel radius at the hole [m]")
    channel_half_angle_deg: float = Field(default=10.0, ge=0.0, le=45.0, description="channel half-angle [deg]")


class PlaneIn(_In):
    """A virtual wall: the tip keeps ``normal · (p − point_m) ≥ margin_m``."""

    point_m: Vec3 = Field(description="a point of the plane [m], world frame")
    normal: Vec3 = Field(description="unit normal toward the allowed side (normalized here)")
    margin_m: Margin = 0.0


class FixturesIn(_In):
    """The fixtures to have on (any left out is off)."""

    tip_in_lesion: TipInLesionIn | None = None
    body_in_lesion: BodyInLesionIn | None = None
    planes: list[PlaneIn] = Field(default_factory=list, max_length=8)


class PlaneOut(BaseModel):
    point_m: Vec3Out
    normal: Vec3Out
    margin_m: float


class FixturesOut(BaseModel):
    """The fixtures in force, and the latest period's state of them."""

    tip_in_lesion: TipInLesionIn | None
    body_in_lesion: BodyInLesionIn | None
    planes: list[PlaneOut]
    active: list[str] = Field(description="names of the fixtures the loop runs now (planes[i] by index)")
    binding: str = Field(description="the fixtures that bound the last step, comma-separated")
    tip_outside_lesion_m: float = Field(description="the tip's signed distance from the lesion wall [m], > 0 outside")
    wall_clearance_m: float = Field(description="the tip's distance from the nearest active wall [m] (0: none on)")


def _spec(body: FixturesIn) -> FixtureSpec:
    try:
        return FixtureSpec(
            tip_in_lesion_m=None if body.tip_in_lesion is None else body.tip_in_lesion.margin_m,
            body_in_lesion=(
                None
                if body.body_in_lesion is None
                else BodySpec(
                    body.body_in_lesion.margin_m,
                    body.body_in_lesion.channel_radius_m,
                    body.body_in_lesion.channel_half_angle_deg,
                )
            ),
            planes=tuple(_plane(p) for p in body.planes),
        )
    except FixtureError as exc:
        raise ApiError(422, "invalid", f"body.{exc}", "body") from None


def _plane(p: PlaneIn) -> PlaneSpec:
    try:
        return PlaneSpec(tuple(p.point_m), tuple(p.normal), p.margin_m)  # type: ignore[arg-type]
    except FixtureError as exc:
        raise ApiError(422, "invalid", f"body.{exc}", "body") from None


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    def _out() -> FixturesOut:
        spec = service.fixtures
        snap = service.snapshot()
        body = spec.body_in_lesion
        return FixturesOut(
            tip_in_lesion=None if spec.tip_in_lesion_m is None else TipInLesionIn(margin_m=spec.tip_in_lesion_m),
            body_in_lesion=(
                None
                if body is None
                else BodyInLesionIn(
                    margin_m=body.margin_m,
                    channel_radius_m=body.channel_radius_m,
                    channel_half_angle_deg=body.channel_half_angle_deg,
                )
            ),
            planes=[PlaneOut(point_m=list(p.point_m), normal=list(p.normal), margin_m=p.margin_m) for p in spec.planes],
            active=[n for n in snap.fixtures.split(",") if n],
            binding=snap.fixture_binding,
            tip_outside_lesion_m=snap.tip_outside_lesion_m,
            wall_clearance_m=snap.wall_clearance_m,
        )

    def _set(cid: str, spec: FixtureSpec) -> FixturesOut:
        ctx.require_holder(cid)
        service.set_fixtures(cid, spec)
        return _out()

    @r.get("/fixtures", response_model=FixturesOut, tags=["fixtures"])
    def get_fixtures() -> FixturesOut:
        """The fixtures in force and, from the latest period, which bind and the tip's distances."""
        return _out()

    @r.put("/fixtures", response_model=FixturesOut, tags=["fixtures"], responses=error_responses(409, 422))
    def put_fixtures(body: FixturesIn, cid: Client) -> FixturesOut:
        """Replace the fixtures in force (holder only); the loop swaps them in at the next period."""
        return _set(cid, _spec(body))

    @r.delete("/fixtures", response_model=FixturesOut, tags=["fixtures"], responses=error_responses(409, 422))
    def delete_fixtures(cid: Client) -> FixturesOut:
        """Turn every fixture off (holder only)."""
        return _set(cid, FixtureSpec())

    @r.post(
        "/fixtures/planes",
        response_model=FixturesOut,
        status_code=201,
        tags=["fixtures"],
        responses=error_responses(409, 422),
    )
    def post_plane(body: PlaneIn, cid: Client) -> FixturesOut:
        """Add a planar wall (holder only)."""
        spec = service.fixtures
        if len(spec.planes) >= 8:
            raise ApiError(422, "invalid", "body: at most 8 planes", "body")
        return _set(cid, FixtureSpec(spec.tip_in_lesion_m, spec.body_in_lesion, (*spec.planes, _plane(body))))

    @r.delete(
        "/fixtures/planes/{index}", response_model=FixturesOut, tags=["fixtures"], responses=error_responses(409, 422)
    )
    def delete_plane(index: Annotated[int, Path(ge=0, le=7, description="planes[index]")], cid: Client) -> FixturesOut:
        """Remove ``planes[index]`` (holder only; the later planes move up one)."""
        spec = service.fixtures
        if index >= len(spec.planes):
            raise ApiError(
                422, "invalid", f"path.index: there is no planes[{index}] ({len(spec.planes)} planes)", "path.index"
            )
        planes = spec.planes[:index] + spec.planes[index + 1 :]
        return _set(cid, FixtureSpec(spec.tip_in_lesion_m, spec.body_in_lesion, planes))

    return r
