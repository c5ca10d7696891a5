"""The tip reference ``p_ref``, one control period ``T`` at a time.

- ``toward``: goal following: the reference moves toward a goal by at most ``v_max · T``.
- ``PathReference``: a path run once at speed ``v``: the straight approach from the reference's
  origin to the path's first point, then the path by arc length (``Polyline``)::

      p_ref(n) = approach(v t_n)          while t_n < t_a,   t_n = n T,  t_a = |approach| / v
      p_ref(n) = path(v (t_n − t_a))      after (clamped to the path's end)

  ``n`` counts the periods the reference has advanced (``advance``): the live loop advances only
  after a solved step, so a held step holds the reference too; ``simulate`` indexes by time.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from workstation.control.trajectory import Polyline
from workstation.core import FloatArray


def toward(p: FloatArray, goal: FloatArray, max_step_m: float) -> FloatArray:
    """``p`` moved toward ``goal`` by at most ``max_step_m`` [m]. Shape (3,)."""
    d = goal - p
    n = float(np.linalg.norm(d))
    if n <= max_step_m:
        return np.array(goal, dtype=float)
    return p + d * (max_step_m / n)


class PathPoint(NamedTuple):
    """The reference of one period."""

    point_m: FloatArray  #: where [m] (world), shape (3,)
    phase: str  #: "approach" (to the path's first point) or "track" (along the path)
    s_m: float  #: arc length along the path [m] (0 during the approach, at most its length)


class PathReference:
    """Approach, then follow a polyline at a constant speed (module docstring).

    Args:
        origin_m: where the reference is when the path starts [m], shape (3,).
        line: the path.
        speed_m_s: reference speed along the approach and the path [m/s] (> 0).
        period_s: control period ``T`` [s].
    """

    def __init__(self, origin_m: FloatArray, line: Polyline, speed_m_s: float, period_s: float) -> None:
        if not (math.isfinite(speed_m_s) and speed_m_s > 0):
            raise ValueError(f"path speed must be positive [m/s], got {speed_m_s}")
        self.line = line
        self.speed_m_s = speed_m_s
        self.period_s = period_s
        self.approach = Polyline.through(np.vstack([np.asarray(origin_m, dtype=float), line.points[0]]))
        #: Duration of the approach ``t_a`` [s].
        self.approach_s = self.approach.length_m / speed_m_s
        total_s = self.approach_s + line.length_m / speed_m_s
        #: The first period whose reference is the path's end (within 1e-9 of a period).
        self.end_period = int(math.ceil(total_s / period_s - 1e-9))
        #: Periods advanced so far.
        self.n = 0

    def at(self, n: int) -> PathPoint:
        """The reference of period ``n`` (0: the origin)."""
        v = self.speed_m_s
        t = n * self.period_s
        if t < self.approach_s:
            return PathPoint(self.approach.at(v * t), "approach", 0.0)
        s = v * (t - self.approach_s)
        return PathPoint(self.line.at(s), "track", min(s, self.line.length_m))

    def at_many(self, count: int) -> tuple[FloatArray, list[str], FloatArray]:
        """``at(n)`` for n = 0..count−1 at once: the points [m] (shape (count, 3)), the phases and the
        arc lengths [m] (shape (count,))."""
        v = self.speed_m_s
        t = np.arange(count) * self.period_s
        approach = t < self.approach_s
        s = v * (t - self.approach_s)
        points = np.where(approach[:, None], self.approach.at_many(v * t), self.line.at_many(s))
        phases = ["approach" if a else "track" for a in approach.tolist()]
        return points, phases, np.where(approach, 0.0, np.minimum(s, self.line.length_m))

    def next_point(self) -> PathPoint:
        """The reference of the coming period (``n + 1``); ``advance`` once it is reached."""
        return self.at(self.n + 1)

    def advance(self) -> None:
        """Count one more period (the live loop: after a solved step)."""
        self.n += 1

    @property
    def done(self) -> bool:
        """The reference has reached the path's end."""
        return self.n >= self.end_period

    @property
    def progress(self) -> float:
        """Fraction of the path's arc length covered at period ``n`` (0 during the approach, 1 when done)."""
        if self.done:
            return 1.0
        length = self.line.length_m
        if length <= 0:
            return 0.0
        t = self.n * self.period_s
        return 0.0 if t < self.approach_s else min(self.speed_m_s * (t - self.approach_s) / length, 1.0)
