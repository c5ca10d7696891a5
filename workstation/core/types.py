"""Array type aliases shared by every layer."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: A float64 array; the shape is given where it is used ("Shape (3, 7)").
FloatArray = NDArray[np.float64]
