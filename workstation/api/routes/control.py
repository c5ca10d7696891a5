"""Lease and mode routes: take/release the control lease, enable/disable motion, e-stop/reset.

The lease is the service's single one (shared with the browser panel); every command here but
the e-stop needs it (409 naming the holder otherwise).
"""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import error_responses
from workstation.api.schemas import ControlOut, StateOut


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    def _control(cid: str) -> ControlOut:
        return ControlOut(holder=service.holder, client_id=cid, lease_timeout_s=ctx.lease_timeout_s)

    @r.post("/control", response_model=ControlOut, tags=["lease"], responses=error_responses(409, 422))
    def take_control(cid: Client) -> ControlOut:
        """Take the single control lease (409 naming the holder if someone else has it)."""
        service.take_control(cid)
        return _control(cid)

    @r.delete("/control", response_model=ControlOut, tags=["lease"], responses=error_responses(409, 422))
    def release_control(cid: Client) -> ControlOut:
        """Give the lease back: motion is disabled and a running path stops."""
        service.release_control(cid)
        return _control(cid)

    @r.post("/enable", response_model=StateOut, tags=["lease"], responses=error_responses(409, 422))
    def enable(cid: Client) -> BaseModel:
        """Enable motion (holder only; 409 while the e-stop is latched). Returns the state after it."""
        service.enable(cid)
        return ctx.fresh_state()

    @r.post("/disable", response_model=StateOut, tags=["lease"], responses=error_responses(409, 422))
    def disable(cid: Client) -> BaseModel:
        """Disable motion (holder only): the robot stops where it is."""
        service.disable(cid)
        return ctx.fresh_state()

    @r.post("/estop", response_model=StateOut, tags=["lease"], responses=error_responses(422))
    def estop(cid: Client) -> BaseModel:
        """E-stop, open to every authenticated client: stops at once and latches."""
        service.estop(cid)
        return ctx.fresh_state()

    @r.post("/estop/reset", response_model=StateOut, tags=["lease"], responses=error_responses(409, 422))
    def estop_reset(cid: Client) -> BaseModel:
        """Clear the e-stop latch (holder only); motion stays disabled until POST /enable."""
        service.reset_estop(cid)
        return ctx.fresh_state()

    return r
