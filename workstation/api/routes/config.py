"""Config routes: ``GET /config`` (the controller settings in force) and ``PATCH /config`` (holder only)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from workstation.api.context import ApiContext
from workstation.api.deps import Client, api_router
from workstation.api.errors import ApiError, error_responses
from workstation.api.schemas import ConfigOut, ConfigPatch
from workstation.service import NotHolderError, ServiceError


def router(ctx: ApiContext) -> APIRouter:
    service = ctx.service
    r = api_router()

    def _config() -> ConfigOut:
        s = service.settings
        return ConfigOut(
            eps_m=s.eps_m,
            polygon_sides=s.polygon_sides,
            weights=list(s.weights),
            tip_speed_max_m_s=s.tip_speed_max_m_s,
            cable_speed_max_m_s=s.cable_speed_max_m_s,
            entry_cone_deg=s.entry_cone_deg,
            rcm_centering_weight=s.rcm_centering_weight,
            posture_weight=s.posture_weight,
            joint_speed_max_rad_s=list(s.joint_speed_max_rad_s),
            relinearizations=s.relinearizations,
        )

    @r.get("/config", response_model=ConfigOut, tags=["config"])
    def get_config() -> ConfigOut:
        """Controller settings in force."""
        return _config()

    @r.patch("/config", response_model=ConfigOut, tags=["config"], responses=error_responses(409, 422))
    def patch_config(body: ConfigPatch, cid: Client) -> ConfigOut:
        """Change controller settings (holder only); swapped in by the loop at the next period."""
        changes: dict[str, Any] = body.model_dump(exclude_none=True)
        if "weights" in changes:
            changes["weights"] = tuple(changes["weights"])
        ctx.require_holder(cid)
        if changes:
            try:
                service.update_settings(cid, **changes)
            except NotHolderError:
                raise
            except ServiceError as exc:  # a value the settings refuse: the client's input
                raise ApiError(422, "invalid", f"body: {exc}", "body") from None
        return _config()

    return r
