"""Control: the per-period QP step (tasks, constraints, piqp), docking into a screw hole, the
reference generators, trajectories and the tool's reachable workspace.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "Controller": "controller",
    "ControllerError": "controller",
    "ControllerSettings": "controller",
    "DockResult": "docking",
    "DockingError": "docking",
    "PathReference": "reference",
    "PiqpSolver": "qp",
    "Polyline": "trajectory",
    "QpProblem": "qp",
    "QpStatus": "qp",
    "StepResult": "controller",
    "ToolWorkspace": "workspace",
    "Unreachable": "workspace",
    "dock": "docking",
    "toward": "reference",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.control.controller import Controller, ControllerError, ControllerSettings, StepResult
    from workstation.control.docking import DockingError, DockResult, dock
    from workstation.control.qp import PiqpSolver, QpProblem, QpStatus
    from workstation.control.reference import PathReference, toward
    from workstation.control.trajectory import Polyline
    from workstation.control.workspace import ToolWorkspace, Unreachable
