"""Lease and mode routes: take/release the control lease, the holder's heartbeat, enable/disable
motion, e-stop/reset.

Each ``POST /control`` that takes the lease issues a new secret ``lease_id``; every command here
but the e-stop needs it as ``X-Lease-Id`` (409 naming the holder otherwise). While motion is
enabled the holder must send a command or ``POST /control/heartbeat`` at least every
``deadman_s``, or the loop disables motion (the lease itself lasts ``lease_timeout_s``).
"""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import error_responses
from workstation.api.schemas import ControlOut, StateOut
from workstation.service import DEADMAN_S


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    def _control(cid: str) -> ControlOut:
        holder = service.holder
        return ControlOut(
            lease_id=ctx.lease_id_of(cid) if holder == cid else None,
            holder=holder,
            client_id=cid,
            lease_timeout_s=ctx.lease_timeout_s,
            deadman_s=DEADMAN_S,
        )

    @r.post("/control", response_model=ControlOut, tags=["lease"], responses=error_responses(409, 422))
    def take_control(cid: Client) -> ControlOut:
        """Take the single control lease: answers a new ``lease_id`` (409 naming the holder if someone
        else has it; the holder's own ``X-Lease-Id`` gets its lease back unchanged)."""
        if service.holder == cid:
            service.heartbeat(cid)
            return _control(cid)
        label = cid.partition(":")[2].partition("#")[0] or None
        _, name = ctx.take_lease(label)
        return _control(name)

    @r.post("/control/heartbeat", response_model=ControlOut, tags=["lease"], responses=error_responses(409, 422))
    def heartbeat(cid: Client) -> ControlOut:
        """The holder is still there (``X-Lease-Id``): while motion is enabled, send this or a command at
        least every ``deadman_s``. Reads (``GET /state``, the stream) never count."""
        service.heartbeat(cid)
        return _control(cid)

    @r.delete("/control", response_model=ControlOut, tags=["lease"], responses=error_responses(409, 422))
    def release_control(cid: Client) -> ControlOut:
        """Give the lease back (``X-Lease-Id``): motion is disabled and a running path stops."""
        service.release_control(cid)
        ctx.forget_lease(cid)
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
        """Clear the e-stop latch (the holder only: token and ``X-Lease-Id``); motion stays disabled
        until POST /enable."""
        service.reset_estop(cid)
        return ctx.fresh_state()

    return r
