"""Requests the control service refuses: the errors its callers catch (the API maps them to HTTP).

Both forms of the service raise them (``ControlProcess`` re-raises the child's by name).
"""

from __future__ import annotations

import math


class ServiceError(RuntimeError):
    """A request the service refuses; the message says why (shown to the operator)."""


class NotHolderError(ServiceError):
    """The caller does not hold the control lease."""


def checked_rate(rate_hz: float) -> float:
    """The loop rate [Hz] if it is usable (1..1000 Hz), else ``ServiceError``."""
    if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 1000.0):
        raise ServiceError(f"rate must be in [1, 1000] Hz, got {rate_hz}")
    return float(rate_hz)
