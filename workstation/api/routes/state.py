"""State routes: ``GET /health`` (no token), ``GET /state`` and the ``/stream`` WebSocket (the snapshot and
the lesion's coverage, ``LiveStateOut``)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect
from pydantic import BaseModel

from workstation.api.context import ApiContext
from workstation.api.deps import API_PREFIX, client_id
from workstation.api.errors import error_responses
from workstation.api.schemas import HealthOut, LiveStateOut
from workstation.core import state_dict

#: WebSocket stream rate: default and largest [Hz].
STREAM_HZ_DEFAULT = 50.0
STREAM_HZ_MAX = 100.0


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = APIRouter(prefix=API_PREFIX)

    def live_state() -> BaseModel:
        return LiveStateOut.model_validate({**state_dict(service.snapshot()), "coverage": ctx.coverage.fraction})

    @r.get("/health", response_model=HealthOut, tags=["state"])
    def health() -> HealthOut:
        """Liveness (no token needed)."""
        return HealthOut(running=service.running, seq=service.snapshot().seq, scene_port=ctx.scene_port)

    @r.get(
        "/state",
        response_model=LiveStateOut,
        tags=["state"],
        dependencies=[Depends(client_id)],
        responses=error_responses(401, 422),
    )
    def state() -> BaseModel:
        """The latest snapshot of the control loop (world frame, SI units) and the lesion's ``coverage``."""
        return live_state()

    @r.websocket("/stream")
    async def stream(ws: WebSocket) -> None:
        """State snapshots as JSON text frames (``LiveStateOut``: with ``coverage``) at ``?hz=`` (default 50, ≤ 100) Hz.

        Auth: ``?token=<token>`` or ``Authorization: Bearer <token>``; a bad token closes with
        4401, a bad ``hz`` with 4422 (the reason says why).
        """
        await ws.accept()
        given = ws.query_params.get("token")
        header = ws.headers.get("authorization", "")
        if given is None and header.lower().startswith("bearer "):
            given = header[7:].strip()
        if not ctx.token_ok(given):
            await ws.close(code=4401, reason="missing or wrong token (?token= or Authorization: Bearer)")
            return
        try:
            hz = float(ws.query_params.get("hz", STREAM_HZ_DEFAULT))
        except ValueError:
            hz = math.nan
        if not (math.isfinite(hz) and 0 < hz <= STREAM_HZ_MAX):
            await ws.close(code=4422, reason=f"hz: must be a number in (0, {STREAM_HZ_MAX:g}]")
            return
        period = 1.0 / hz
        send: Callable[[str], Any] = ws.send_text
        next_t = time.monotonic()
        try:
            while True:
                await send(live_state().model_dump_json())
                next_t += period
                delay = next_t - time.monotonic()
                if delay < -period:  # fell behind (slow client): do not burst to catch up
                    next_t = time.monotonic()
                    delay = 0.0
                await asyncio.sleep(max(delay, 0.0))
        except (WebSocketDisconnect, RuntimeError, OSError):
            return

    return r
