"""The bottom layer every package may use: the published state and its JSON shape, the
anatomy's geometry, real-time scheduling and CPU placement, array type aliases.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "Anatomy": "anatomy",
    "DEFAULT_ANATOMY": "anatomy",
    "FRAME_COLUMNS": "state",
    "FloatArray": "types",
    "IDLE_POLL_AUTO_HZ": "realtime",
    "IDLE_POLL_CHOICES": "realtime",
    "IdlePoller": "realtime",
    "LesionPath": "anatomy",
    "Mode": "state",
    "STATE_FIELDS": "state_schema",
    "ScrewHole": "anatomy",
    "Snapshot": "state",
    "StateOut": "state_schema",
    "available_cpus": "realtime",
    "check_cpu": "realtime",
    "default_loop_cpu": "realtime",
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
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.core.anatomy import DEFAULT_ANATOMY, Anatomy, LesionPath, ScrewHole, ray_hit_lesion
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
    from workstation.core.state import FRAME_COLUMNS, Mode, Snapshot, read_only
    from workstation.core.state_schema import STATE_FIELDS, StateOut, state_dict, state_out
    from workstation.core.types import FloatArray
