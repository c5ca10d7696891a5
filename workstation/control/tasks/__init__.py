"""Least-squares tasks of the control QP, each owning its rows (see ``base`` for the contract)."""

from workstation.control.tasks.base import DiagonalTask, RowTask, TaskRows
from workstation.control.tasks.posture import Posture
from workstation.control.tasks.rcm_centering import RcmCentering
from workstation.control.tasks.regularization import Regularization
from workstation.control.tasks.tip import TipTracking

__all__ = [
    "DiagonalTask",
    "Posture",
    "RcmCentering",
    "Regularization",
    "RowTask",
    "TaskRows",
    "TipTracking",
]
