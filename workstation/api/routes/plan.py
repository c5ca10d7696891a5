"""Plan route: ``GET /plan``, the reach study ``serve --plan DIR`` loaded (404 without one).

The plan is the app's ``state.plan`` (a dict, ``studies.load_plan``'s form), set by ``serve``;
the answer adds the coverage from the hole the robot is docked in now.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from workstation.api.context import ApiContext
from workstation.api.deps import api_router
from workstation.api.errors import ApiError, error_responses


class PlanChoice(BaseModel):
    """One hole at one insertion depth and the share of the lesion's voxels the tip holds there."""

    hole: str
    insertion_m: float
    coverage: float | None = Field(
        description="share of the lesion's voxels the tip can hold from there, 0..1 (planned reach; what the tool "
        "did sweep is GET /coverage)"
    )


class PlanCase(BaseModel):
    """One case of the study (``rank`` None when it did not finish ok)."""

    hole: str
    insertion_m: float
    status: str
    error: str | None = None
    coverage: float | None = Field(default=None, description="planned reach, 0..1 (as PlanChoice.coverage)")
    n_voxels: int | None = None
    n_reachable: int | None = None
    tilt_mean_deg: float | None = None
    rank: int | None = None


class PlanOut(BaseModel):
    """The loaded reach plan: the recommendation, the ranking, every case, and the current hole's
    best coverage (``current`` None when that hole is not in the study)."""

    study: str
    dir: str
    voxel_m: float | None
    lesion_hole: str
    best: PlanChoice | None
    hole_ranking: list[str]
    cases: list[PlanCase]
    docked_hole: str
    current: PlanChoice | None


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    @r.get("/plan", response_model=PlanOut, tags=["plan"], responses=error_responses(404))
    def get_plan(request: Request) -> PlanOut:
        """The reach plan (``serve --plan DIR``): the best hole and depth, and the current hole's coverage."""
        plan: dict[str, Any] | None = getattr(request.app.state, "plan", None)
        if plan is None:
            raise ApiError(404, "not_found", "no reach plan is loaded (serve --plan DIR, DIR from workstation sweep)")
        docked = service.holes[service.snapshot().hole_index].name
        here = plan["voxels"].get(docked)
        current = (
            None
            if here is None
            else PlanChoice(hole=docked, insertion_m=here["insertion_m"], coverage=here["coverage"])
        )
        fields = {k: plan[k] for k in ("study", "dir", "voxel_m", "lesion_hole", "best", "hole_ranking", "cases")}
        return PlanOut(**fields, docked_hole=docked, current=current)

    return r
