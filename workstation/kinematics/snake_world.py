"""The world's snake: the physical plant with the errors of a real cable-driven tube.

``SnakeErrors`` are the snake's part of a world (``kinematics.world``): friction hysteresis and
backlash of the cable (``hysteresis.CableHysteresis`` with ``λ = h``: on a reversal the bend
stands still, then follows smoothly) and the tube's bending stiffness relative to the nominal
plant's (``k̄_true = stiffness_scale · k̄``, so a stiffer tube stretches the cable more and
bends less for the same cable). ``WorldSnake`` is that snake with its state: the motor moves,
``tip()`` is where the tip is. ``characterization_sweeps`` measures it as a lab would.
Only the plant side (the world, the simulated drivers) holds one; the controller never does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics.hysteresis import CableHysteresis, HysteresisParams
from workstation.kinematics.snake_physics import PlantParams, SnakePlant


@dataclass(frozen=True)
class SnakeErrors:
    """How the real snake differs from the nominal plant.

    Attributes:
        hysteresis_m: width of the friction hysteresis loop in cable displacement [m]; on a
            reversal the bend lags the motor by up to this much, smoothly.
        backlash_m: cable slack taken up on each reversal before the bend moves at all [m].
        stiffness_scale: the real tube's bending stiffness over the nominal plant's [-].
    """

    hysteresis_m: float = 0.0
    backlash_m: float = 0.0
    stiffness_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stiffness_scale) and 0.5 <= self.stiffness_scale <= 2.0):
            raise ValueError(f"stiffness_scale must be in [0.5, 2], got {self.stiffness_scale!r}")
        self.hysteresis_params(PlantParams().q_max_m)  # validates the widths

    def hysteresis_params(self, q_max_m: float) -> HysteresisParams:
        """The cable operator of these errors: play ``b``, Dahl ``h`` with ``λ = h``."""
        return HysteresisParams(self.backlash_m, self.hysteresis_m, self.hysteresis_m, q_max_m)


class WorldSnake:
    """The real snake with its cable state.

    Args:
        errors: the snake's errors.
        q0_m: the motor's cable position at the start [m] (the cable at rest there).
        params: the nominal plant's parameters (scaled by ``errors.stiffness_scale``).
    """

    def __init__(self, errors: SnakeErrors, q0_m: float = 0.0, params: PlantParams | None = None) -> None:
        base = params or PlantParams()
        self.errors = errors
        self.plant = SnakePlant(
            replace(base, joint_stiffness_mean_nm_per_rad=base.joint_stiffness_mean_nm_per_rad * errors.stiffness_scale)
        )
        self.cable = CableHysteresis(errors.hysteresis_params(base.q_max_m), q0_m)

    @property
    def q_bend_m(self) -> float:
        """The cable displacement the bend follows [m] (after slack and friction)."""
        return self.cable.q_bend_m

    def move(self, q_motor_m: float) -> float:
        """Move the cable motor to ``q_motor_m`` [m]; returns ``q_bend`` [m]."""
        return self.cable.update(q_motor_m)

    def tip(self) -> FloatArray:
        """Tip position ``p_base_tip`` [m] in the snake base frame now. Shape (3,)."""
        return self.plant.tip(self.q_bend_m)


def sweep_program(q_max_m: float = 0.009, points_per_mm: int = 25) -> FloatArray:
    """The motor positions of a characterization [m], in order: two full loading/unloading cycles
    ``0 → q_max → 0``, then partial loops (``0 → ¾ → ¼ → ¾ → 0`` of the range) for the transitions
    after reversals in mid-range. Shape (N,)."""
    turns = [0.0, 1.0, 0.0, 1.0, 0.0, 0.75, 0.25, 0.75, 0.0]
    pieces = []
    for a, b in zip(turns[:-1], turns[1:], strict=True):
        n = max(2, int(round(abs(b - a) * q_max_m * 1e3 * points_per_mm)))
        pieces.append(np.linspace(a, b, n, endpoint=False) * q_max_m)
    pieces.append(np.array([turns[-1] * q_max_m]))
    return np.concatenate(pieces)


def characterization_sweeps(
    errors: SnakeErrors, noise_m: float = 1e-4, seed: int = 0, program: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Measure the snake's tip along ``program`` (default ``sweep_program()``) as a lab's tracker
    would: Gaussian noise ``noise_m`` (1 σ per axis) on the tip in the snake base frame.

    Returns:
        ``(q_motor [m] shape (N,), direction shape (N,) (+1 loading, −1 unloading: the motor's
        last motion), tip [m] shape (N, 3))``.
    """
    q = sweep_program() if program is None else np.asarray(program, dtype=float)
    snake = WorldSnake(errors, float(q[0]))
    rng = np.random.default_rng(seed)
    tips = np.empty((len(q), 3))
    direction = np.empty(len(q))
    last = 1.0
    for i, v in enumerate(q.tolist()):
        if i > 0 and v != q[i - 1]:
            last = 1.0 if v > q[i - 1] else -1.0
        direction[i] = last
        snake.move(v)
        tips[i] = snake.tip()
    tips += rng.normal(0.0, noise_m, tips.shape)
    return q, direction, tips
