"""Motion routes (holder only): ``PUT /target`` and ``/paths`` (run, progress, cancel).

Targets and path points outside the tool's reachable workspace for the current entry, and path
speeds above the reference speed limit, get 422 naming the field; the lease is checked first,
so a caller without it learns the holder (409).
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Path

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import ApiError, error_responses
from workstation.api.schemas import PathIn, PathStatus, TargetIn, TargetOut
from workstation.control import Polyline

#: Unreachable points listed in one 422 message.
UNREACHABLE_LISTED = 5

PathId = Annotated[int, Path(ge=1, le=2**31, description="id from POST /paths")]


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    @r.put("/target", response_model=TargetOut, tags=["motion"], responses=error_responses(409, 422))
    def put_target(body: TargetIn, cid: Client) -> TargetOut:
        """Post a tip target [m]; the reference moves toward it at the tip speed limit (stops a path)."""
        p = np.asarray(body.position_m, dtype=float)
        ctx.require_holder(cid)  # the lease before the geometry: a non-holder learns who holds it
        why = ctx.workspace().why_unreachable(p)
        if why is not None:
            raise ApiError(
                422, "unreachable", f"body.position_m: outside the reachable workspace: {why}", "body.position_m"
            )
        service.set_target(cid, p)
        return TargetOut(position_m=p.tolist())

    @r.post("/paths", response_model=PathStatus, status_code=201, tags=["motion"], responses=error_responses(409, 422))
    def post_path(body: PathIn, cid: Client) -> PathStatus:
        """Run a path once (approach its first point, then follow it); returns its id and status."""
        ctx.require_holder(cid)
        vmax = service.settings.reference_speed_max_m_s
        if body.speed_m_s is not None and body.speed_m_s > vmax:
            raise ApiError(
                422,
                "invalid",
                f"body.speed_m_s: {body.speed_m_s} m/s is above {vmax:.4g} m/s, 90 % of the tip speed limit "
                f"{service.settings.tip_speed_max_m_s} m/s",
                "body.speed_m_s",
            )
        pts = np.asarray(body.points_m, dtype=float)
        bad = ctx.workspace().check_path(pts)
        if bad:
            listed = "; ".join(
                f"body.points_m[{u.index}] = ({u.position_m[0]:.4f}, {u.position_m[1]:.4f}, {u.position_m[2]:.4f}) m: "
                f"{u.reason}"
                for u in bad[:UNREACHABLE_LISTED]
            )
            more = f" (+{len(bad) - UNREACHABLE_LISTED} more)" if len(bad) > UNREACHABLE_LISTED else ""
            raise ApiError(
                422,
                "unreachable",
                f"{len(bad)} of {len(pts)} points outside the reachable workspace: {listed}{more}",
                f"body.points_m[{bad[0].index}]",
            )
        speed = vmax if body.speed_m_s is None else body.speed_m_s
        line = Polyline.through(pts, closed=body.closed)
        path_id = service.run_path(cid, pts, speed, body.closed)
        ctx.recordings.note_path(path_id, pts, speed, body.closed)
        ctx.remember_path(path_id, line, speed)
        return ctx.path_status(path_id)

    @r.get("/paths/{path_id}", response_model=PathStatus, tags=["motion"], responses=error_responses(404, 422))
    def get_path(path_id: PathId) -> PathStatus:
        """Progress of a path: segment index, fraction of its length done, state."""
        return ctx.path_status(path_id)

    @r.delete("/paths/{path_id}", response_model=PathStatus, tags=["motion"], responses=error_responses(404, 409, 422))
    def delete_path(path_id: PathId, cid: Client) -> PathStatus:
        """Cancel a path: the tip holds where it is (an ended path's status is returned as is)."""
        status = ctx.path_status(path_id)
        if status.state in ("waiting", "approaching", "running"):
            service.stop_path(cid)
            status = ctx.path_status(path_id)
        return status

    return r
