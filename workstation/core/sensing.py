"""A tip sensor's sample as the controller receives it: when it was taken, where, in which frame.

Frames: ``"snakebase"`` (a shape sensor along the snake, e.g. FBG fibres: the tip relative to
the snake's base, z along the shaft, x in the bending plane) and ``"anatomy"`` (a tracker
registered to the patient, e.g. an electromagnetic one: the coordinates the anatomy and the
paths are given in). Stamps are on the loop's clock [s].
"""

from __future__ import annotations

from typing import NamedTuple

from workstation.core.types import FloatArray

#: The frames a tip sensor reports in.
SENSOR_FRAMES = ("snakebase", "anatomy")


class TipSample(NamedTuple):
    """One tip measurement.

    Attributes:
        stamp_s: when the tip was where the sample says (not when it arrived) [s].
        p_m: the tip [m] in ``frame``. Shape (3,).
        frame: one of ``SENSOR_FRAMES``.
    """

    stamp_s: float
    p_m: FloatArray
    frame: str
