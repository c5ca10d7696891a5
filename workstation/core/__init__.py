"""The bottom layer every package may use: the published state and its JSON shape, the anatomy's
geometry, closed surfaces (signed distance) and coverage grid, real-time scheduling, array types.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "Anatomy": "anatomy",
    "COVERAGE_COLUMN": "coverage",
    "COVERAGE_RADIUS_M": "coverage",
    "COVERAGE_VOXEL_M": "coverage",
    "ClosedSurface": "surface",
    "CoverageGrid": "coverage",
    "DEFAULT_ANATOMY": "anatomy",
    "FRAME_COLUMNS": "state",
    "FloatArray": "types",
    "IDLE_POLL_AUTO_HZ": "realtime",
    "IDLE_POLL_CHOICES": "realtime",
    "IdlePoller": "realtime",
    "LESION_MAX_EXTENT_M": "surface",
    "LesionPath": "anatomy",
    "Mode": "state",
    "SENSOR_FRAMES": "sensing",
    "STATE_FIELDS": "state_schema",
    "SurfaceError": "surface",
    "anatomy_lesion": "surface",
    "ScrewHole": "anatomy",
    "Snapshot": "state",
    "TipSample": "sensing",
    "WORLD_COLUMNS": "state",
    "StateOut": "state_schema",
    "available_cpus": "realtime",
    "check_cpu": "realtime",
    "coverage_over": "coverage",
    "default_loop_cpu": "realtime",
    "ellipsoid_surface": "surface",
    "other_cpus": "realtime",
    "pin_to_cpu": "realtime",
    "ray_hit_lesion": "anatomy",
    "read_only": "state",
    "resolve_idle_poll": "realtime",
    "running_in_vm": "realtime",
    "scheduled": "realtime",
    "set_normal": "realtime",
    "state_dict": "state_schema",
    "state_out": "state_schema",
    "threads_off_cpu": "realtime",
    "try_fifo": "realtime",
    "unpack_mask": "coverage",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.core.anatomy import DEFAULT_ANATOMY, Anatomy, LesionPath, ScrewHole, ray_hit_lesion
    from workstation.core.coverage import (
        COVERAGE_COLUMN,
        COVERAGE_RADIUS_M,
        COVERAGE_VOXEL_M,
        CoverageGrid,
        coverage_over,
        unpack_mask,
    )
    from workstation.core.realtime import (
        IDLE_POLL_AUTO_HZ,
        IDLE_POLL_CHOICES,
        IdlePoller,
        available_cpus,
        check_cpu,
        default_loop_cpu,
        other_cpus,
        pin_to_cpu,
        resolve_idle_poll,
        running_in_vm,
        scheduled,
        set_normal,
        threads_off_cpu,
        try_fifo,
    )
    from workstation.core.sensing import SENSOR_FRAMES, TipSample
    from workstation.core.state import FRAME_COLUMNS, WORLD_COLUMNS, Mode, Snapshot, read_only
    from workstation.core.state_schema import STATE_FIELDS, StateOut, state_dict, state_out
    from workstation.core.surface import (
        LESION_MAX_EXTENT_M,
        ClosedSurface,
        SurfaceError,
        anatomy_lesion,
        ellipsoid_surface,
    )
    from workstation.core.types import FloatArray
