"""An entry as the controller and the docking take it: the RCM point and a unit axis into the body."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from workstation.core import FloatArray


def checked_entry(
    point: Sequence[float] | FloatArray,
    axis: Sequence[float] | FloatArray,
    error: type[ValueError],
    point_name: str,
    axis_name: str,
) -> tuple[FloatArray, FloatArray]:
    """``(r [m], n)``: the point as 3 finite numbers and the axis normalized, or ``error`` naming the field.

    Shapes (3,) each.
    """
    r = np.asarray(point, dtype=float)
    n = np.asarray(axis, dtype=float)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise error(f"{point_name} must be 3 finite numbers [m], got {point}")
    norm = float(np.linalg.norm(n)) if n.shape == (3,) else 0.0
    if not (math.isfinite(norm) and norm > 1e-9):
        raise error(f"{axis_name} must be a non-zero finite 3-vector, got {axis}")
    return r, n / norm
