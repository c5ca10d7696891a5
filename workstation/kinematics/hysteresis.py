"""Cable hysteresis as an operator on the motor's cable displacement ``q`` [m]: slack, then friction.

A play of width ``b`` (backlash: on a reversal the motor takes up the slack before the cable
moves), then a Dahl friction element of loop width ``h`` and transition length ``λ`` [m]:

    y ← min(max(y, q − b/2), q + b/2)                              (play)
    z ← s·h/2 + (z − s·h/2)·exp(−|Δy| / λ),   s = sign(Δy)          (Dahl; λ = 0: a play of width h)
    q_bend = clamp(y − z, 0, q_max)

``q_bend`` is the cable displacement the bend follows. Loading, the bend lags the motor by
``(b + h)/2``; unloading, it leads by as much. With ``λ = h`` the bend stands still at a
reversal and follows smoothly (``dq_bend/dy = e^{−Δ/h}`` after a reversal from a saturated
branch): the world's snake (``snake_world``). The fitted direction-dependent model
(``snake.DirectionalSnakeModel``) fits ``b``, ``h`` and ``λ`` to characterization data.
The state starts at rest: ``y = q_0``, ``z = 0`` (slack centred, no friction memory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workstation.core import FloatArray


@dataclass(frozen=True)
class HysteresisParams:
    """Parameters of the operator (module docstring), all cable displacements [m].

    Attributes:
        backlash_m: play width ``b`` (slack taken up on each reversal).
        hysteresis_m: Dahl loop width ``h``.
        transition_m: Dahl transition length ``λ`` (0: the friction acts as a second play).
        q_max_m: upper end of the bend's range (the lower end is 0).
    """

    backlash_m: float = 0.0
    hysteresis_m: float = 0.0
    transition_m: float = 0.0
    q_max_m: float = 0.009

    def __post_init__(self) -> None:
        for name in ("backlash_m", "hysteresis_m", "transition_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 0.005):
                raise ValueError(f"{name} must be in [0, 0.005] m, got {v!r}")
        if not (math.isfinite(self.q_max_m) and self.q_max_m > 0):
            raise ValueError(f"q_max_m must be > 0, got {self.q_max_m!r}")

    @property
    def width_m(self) -> float:
        """Full loop width ``b + h`` [m]: loading and unloading bends differ by this much of cable."""
        return self.backlash_m + self.hysteresis_m


class CableHysteresis:
    """The operator with its state ``(y, z)``; ``update(q)`` moves the motor to ``q`` and returns ``q_bend``.

    Args:
        params: the operator's widths.
        q0_m: the motor's start position [m] (the state starts at rest there).
    """

    def __init__(self, params: HysteresisParams, q0_m: float = 0.0) -> None:
        self.params = params
        self._half_b = 0.5 * params.backlash_m
        self._half_h = 0.5 * params.hysteresis_m
        self._lam = params.transition_m
        self._q_max = params.q_max_m
        self.reset(q0_m)

    def reset(self, q0_m: float) -> None:
        """At rest at ``q0_m`` [m]: slack centred, no friction memory."""
        self.y = float(q0_m)
        self.z = 0.0
        self.q_m = float(q0_m)

    @property
    def q_bend_m(self) -> float:
        """The cable displacement the bend follows now [m]."""
        return min(max(self.y - self.z, 0.0), self._q_max)

    def update(self, q_m: float) -> float:
        """Move the motor to ``q_m`` [m] (monotonically from the last position); returns ``q_bend`` [m]."""
        q = float(q_m)
        y = min(max(self.y, q - self._half_b), q + self._half_b)
        dy = y - self.y
        if dy != 0.0:
            target = self._half_h if dy > 0.0 else -self._half_h
            if self._lam > 0.0:
                self.z = target + (self.z - target) * math.exp(-abs(dy) / self._lam)
            else:
                self.z = target
        self.y = y
        self.q_m = q
        return self.q_bend_m

    def run(self, q_m: FloatArray) -> FloatArray:
        """``update`` along a sequence of motor positions [m], in order. Shape (N,) → (N,)."""
        return np.array([self.update(float(v)) for v in np.asarray(q_m, dtype=float)])

    def copy(self) -> CableHysteresis:
        """An operator with the same parameters and state."""
        out = CableHysteresis(self.params, self.q_m)
        out.y, out.z = self.y, self.z
        return out
