"""Constraints of the control QP, each owning its rows (see ``base`` for the contract)."""

from workstation.control.constraints.base import Box, Rows
from workstation.control.constraints.entry_cone import EntryCone
from workstation.control.constraints.limits import PositionLimits, SingularityMargins, VelocityLimits
from workstation.control.constraints.rcm import RcmPolygon
from workstation.control.constraints.shaft_range import ShaftRange
from workstation.control.constraints.tip_speed import TipSpeed
from workstation.control.linearization import StepContext

__all__ = [
    "Box",
    "EntryCone",
    "PositionLimits",
    "RcmPolygon",
    "Rows",
    "ShaftRange",
    "SingularityMargins",
    "StepContext",
    "TipSpeed",
    "VelocityLimits",
]
