"""Entry routes: ``GET /entries`` (the cup's screw holes) and ``PUT /entry`` (dock into one)."""

from __future__ import annotations

import time

from fastapi import APIRouter

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import ApiError, error_responses
from workstation.api.schemas import EntryIn, EntryOut


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    def _entries() -> list[EntryOut]:
        docked = service.snapshot().hole_index
        return [
            EntryOut(
                index=i,
                name=h.name,
                point_m=list(h.point_m),
                axis=list(h.axis),
                latitude_deg=h.latitude_deg,
                longitude_deg=h.longitude_deg,
                docked=i == docked,
            )
            for i, h in enumerate(service.holes)
        ]

    @r.get("/entries", response_model=list[EntryOut], tags=["entries"])
    def entries() -> list[EntryOut]:
        """The cup's screw holes (RCM points and axes into the body)."""
        return _entries()

    @r.put("/entry", response_model=EntryOut, tags=["entries"], responses=error_responses(409, 422))
    def put_entry(body: EntryIn, cid: Client) -> EntryOut:
        """Dock into a screw hole (holder only, motion disabled; docking takes milliseconds)."""
        names = [h.name for h in service.holes]
        if body.name is not None:
            if body.name not in names:
                raise ApiError(422, "invalid", f"body.name: no hole named {body.name!r} (have {names})", "body.name")
            idx = names.index(body.name)
        else:
            idx = int(body.index)  # type: ignore[arg-type]
            if idx >= len(names):
                raise ApiError(422, "invalid", f"body.index: must be in 0..{len(names) - 1}, got {idx}", "body.index")
        ctx.require_holder(cid)
        service.redock(cid, idx)
        ctx.coverage.reset(after_seq=service.snapshot().seq + 1)  # coverage restarts after a re-dock
        t_end = time.monotonic() + 1.0  # show the new entry if the loop docks within a second
        while service.running and service.snapshot().hole_index != idx and time.monotonic() < t_end:
            time.sleep(service.period_s)
        return _entries()[idx]

    return r
