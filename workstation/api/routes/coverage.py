"""Coverage routes: ``GET /coverage`` (what the tool has swept of the lesion: the share, the grid, the
covered voxels as a packed mask or their centres) and ``POST /coverage/reset`` (holder only: 409
naming the holder otherwise).

Not the reach plan's ``coverage`` (``GET /plan``: the share of the lesion the tip *can* hold from a
hole); this one is what it *did* reach, voxels within the tool's radius of the true tip's path.
"""

from __future__ import annotations

import base64
from typing import Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import error_responses
from workstation.api.schemas import Vec3Out


class CoverageOut(BaseModel):
    """The lesion's coverage: a world-aligned voxel grid; a voxel is covered once its centre came within
    ``radius_m`` of the true tip's path (``Snapshot.tip_m``)."""

    fraction: float = Field(ge=0.0, le=1.0, description="n_covered / n_voxels")
    voxel_m: float = Field(description="voxel edge [m]")
    radius_m: float = Field(description="swept radius around the tip [m]")
    n_voxels: int = Field(description="voxels whose centre is inside the lesion")
    n_covered: int = Field(description="of them, those swept")
    shape: list[int] = Field(min_length=3, max_length=3, description="voxels along world x, y, z")
    origin_m: Vec3Out = Field(
        description="centre of voxel (0, 0, 0) [m]; voxel (i, j, k) at origin_m + voxel_m (i, j, k)",
    )
    seq: int = Field(description="the last period swept (Snapshot.seq)")
    hole_index: int = Field(description="the hole the coverage is of (it restarts in another hole)")
    version: int = Field(description="changes whenever the covered set changed")
    lost_periods: int = Field(description="periods the tracker missed (their gap bridged by a straight segment)")
    covered_mask: str = Field(
        description="base64 of the covered voxels as bits in C order over shape (numpy packbits, big-endian)"
    )
    inside_mask: str = Field(description="the same for the voxels inside the lesion")
    covered_m: list[Vec3Out] | None = Field(
        default=None, description="centres of the covered voxels [m] (only with ?points=true)"
    )


def _out(status: dict[str, Any]) -> CoverageOut:
    for key in ("covered_mask", "inside_mask"):
        status[key] = base64.b64encode(status[key]).decode("ascii")
    if "covered_m" in status:
        status["covered_m"] = status["covered_m"].tolist()
    return CoverageOut(**status)


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    @r.get("/coverage", response_model=CoverageOut, response_model_exclude_none=True, tags=["coverage"])
    def coverage(points: bool = Query(False, description="also list the covered voxels' centres")) -> CoverageOut:
        """What the tool has swept of the lesion (the share, the grid and the covered voxels)."""
        return _out(ctx.coverage.status(mask=True, points=points))

    @r.post(
        "/coverage/reset",
        response_model=CoverageOut,
        response_model_exclude_none=True,
        tags=["coverage"],
        responses=error_responses(409, 422),
    )
    def reset(cid: Client) -> CoverageOut:
        """Start the coverage again from nothing (holder only, ``X-Lease-Id``): the periods already
        published are not swept again."""
        ctx.require_holder(cid)
        ctx.coverage.reset(after_seq=service.snapshot().seq)
        return _out(ctx.coverage.status(mask=True))

    return r
