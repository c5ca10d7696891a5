"""The control service: the fixed-rate loop that owns the robot (``ControlService``), the same loop in
its own process (``ControlProcess``), the contract both keep (``ControlPort``), the lease, coverage.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "COVERAGE_HZ": "coverage",
    "CoverageTracker": "coverage",
    "ControlPort": "port",
    "ControlProcess": "loop_process",
    "ControlRequests": "port",
    "ControlService": "control_service",
    "DEADMAN_S": "lease",
    "DEFAULT_INSERTION_M": "docking",
    "NotHolderError": "errors",
    "Reach": "reach",
    "ServiceError": "errors",
    "SHUTDOWN": "control_service",
    "SnapshotRing": "snapshot_ring",
    "checked_rate": "errors",
    "docked_q": "docking",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.service.control_service import SHUTDOWN, ControlService
    from workstation.service.coverage import COVERAGE_HZ, CoverageTracker
    from workstation.service.docking import DEFAULT_INSERTION_M, docked_q
    from workstation.service.errors import NotHolderError, ServiceError, checked_rate
    from workstation.service.lease import DEADMAN_S
    from workstation.service.loop_process import ControlProcess
    from workstation.service.port import ControlPort, ControlRequests
    from workstation.service.reach import Reach
    from workstation.service.snapshot_ring import SnapshotRing
