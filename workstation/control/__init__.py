"""Control: the per-period QP step (tasks, constraints, piqp), the virtual fixtures, docking into a
screw hole and its pivot calibration, the reference generators, trajectories and the tool's reachable workspace.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "BodySpec": "fixtures",
    "Controller": "controller",
    "ControllerError": "controller",
    "ControllerSettings": "controller",
    "DockResult": "docking",
    "DockingError": "docking",
    "FeedbackError": "tip_feedback",
    "FeedbackSettings": "tip_feedback",
    "FixtureError": "fixtures",
    "FixtureSpec": "fixtures",
    "PathReference": "reference",
    "PiqpSolver": "qp",
    "PivotError": "pivot_calibration",
    "PivotFit": "pivot_calibration",
    "PlaneSpec": "fixtures",
    "Polyline": "trajectory",
    "QpProblem": "qp",
    "QpStatus": "qp",
    "StepResult": "controller",
    "TipCorrection": "tip_feedback",
    "ToolWorkspace": "workspace",
    "Unreachable": "workspace",
    "build_fixtures": "fixtures",
    "calibrated_tool": "pivot_calibration",
    "dock": "docking",
    "fit_pivot": "pivot_calibration",
    "fit_pivot_q": "pivot_calibration",
    "load_kernel": "controller",
    "pivot_axes": "pivot_calibration",
    "toward": "reference",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.control.controller import Controller, ControllerError, ControllerSettings, StepResult, load_kernel
    from workstation.control.docking import DockingError, DockResult, dock
    from workstation.control.fixtures import BodySpec, FixtureError, FixtureSpec, PlaneSpec, build_fixtures
    from workstation.control.pivot_calibration import (
        PivotError,
        PivotFit,
        calibrated_tool,
        fit_pivot,
        fit_pivot_q,
        pivot_axes,
    )
    from workstation.control.qp import PiqpSolver, QpProblem, QpStatus
    from workstation.control.reference import PathReference, toward
    from workstation.control.tip_feedback import FeedbackError, FeedbackSettings, TipCorrection
    from workstation.control.trajectory import Polyline
    from workstation.control.workspace import ToolWorkspace, Unreachable
