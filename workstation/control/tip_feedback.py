"""The tip the controller tracks, corrected: a direction-dependent snake model and a tip sensor.

Per period at time ``t`` with the measured ``q``, the correction ``δ(t)`` [m] (controller frame)
is subtracted from the reference: the controller drives its model tip to ``p_ref − δ`` so that
the real tip, ``model + δ``, reaches ``p_ref``. Two parts:

- the model's: with a ``DirectionalSnakeModel``, ``δ_m = R (curve(q_bend) − curve(q))`` with
  ``q_bend`` from the cable hysteresis run on the measured cable (the controller's own estimate);
- the sensor's: each sample (taken at ``t_s``) is compared with the tip predicted then,
  ``p̂(t_s) = model(q(t_s)) + δ_m(t_s)`` in the sensor's frame (latency compensated by the stamp);
  the innovation ``r = p − p̂(t_s) − δ̂`` updates ``δ̂ ← δ̂ + α r``, ``α = 1 − e^{−Δt/τ}``.
  A sample with ``|r|`` above the gate is rejected (after ``reacquire_after`` in a row the
  estimate restarts from their median); the first samples are taken without a gate.
  With no sample for ``timeout_s``, ``δ̂`` returns to 0 at ``fallback_speed_m_s``: the model alone.

The sensor's frame comes with its samples (``core.TipSample``); nothing here knows the world.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from workstation.core import SENSOR_FRAMES, FloatArray, TipSample
from workstation.kinematics import CableHysteresis, DirectionalSnakeModel, RobotModel, SnakeModel, ur5

#: States of the correction (``TipCorrection.state``; the ``feedback`` column of frames.csv).
STATES = ("none", "model", "sensor", "stale")


class FeedbackError(ValueError):
    """Invalid feedback settings or a sample in an unknown frame."""


@dataclass(frozen=True)
class FeedbackSettings:
    """Tunables of the sensor estimate (SI units).

    Attributes:
        time_constant_s: τ of the offset filter per sensor frame, ``(snakebase, anatomy)`` [s]:
            short for a shape sensor (fast, quiet), longer for a tracker (noisier, slower).
        model_time_constant_s: the same with a direction-dependent model, which already follows
            the snake's reversals: the sensor then only corrects slow errors, and averages longer.
        gate_m: innovations larger than this are outliers [m].
        reacquire_after: this many rejected samples in a row restart the estimate.
        acquire_samples: the first samples, taken without the gate (their median starts ``δ̂``).
        timeout_s: no accepted sample for this long: the model alone [s].
        fallback_speed_m_s: how fast ``δ̂`` returns to 0 then [m/s] (no jump).
        offset_max_m: a larger estimate is not believed (the samples are rejected) [m].
        offset_speed_max_m_s: the applied sensor offset changes at most this fast [m/s].
    """

    time_constant_s: tuple[float, float] = (0.03, 0.12)
    model_time_constant_s: tuple[float, float] = (0.1, 0.5)
    gate_m: float = 0.002
    reacquire_after: int = 5
    acquire_samples: int = 3
    timeout_s: float = 0.25
    fallback_speed_m_s: float = 0.002
    offset_max_m: float = 0.005
    offset_speed_max_m_s: float = 0.02

    def __post_init__(self) -> None:
        checks = {
            "gate_m": (self.gate_m, 1e-4, 0.02),
            "timeout_s": (self.timeout_s, 0.01, 5.0),
            "fallback_speed_m_s": (self.fallback_speed_m_s, 1e-4, 0.05),
            "offset_max_m": (self.offset_max_m, 1e-4, 0.02),
            "offset_speed_max_m_s": (self.offset_speed_max_m_s, 1e-4, 0.1),
        }
        for name, (v, lo, hi) in checks.items():
            if not (math.isfinite(v) and lo <= v <= hi):
                raise FeedbackError(f"feedback.{name}: must be in [{lo}, {hi}], got {v!r}")
        for name in ("time_constant_s", "model_time_constant_s"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and 0 < x <= 5 for x in v):
                raise FeedbackError(f"feedback.{name}: need 2 times in (0, 5] s, got {v!r}")
        for name in ("reacquire_after", "acquire_samples"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 100):
                raise FeedbackError(f"feedback.{name}: must be an integer in [1, 100], got {v!r}")


@dataclass
class FeedbackCounts:
    """What the sensor estimate did over a run."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0
    too_old: int = 0
    reacquired: int = 0
    stale_periods: int = 0


class TipCorrection:
    """The correction ``δ`` of one run (module docstring).

    Args:
        robot: the controller's model (its snake: the one-curve model or the directional model's curve).
        q0: the measured start configuration. Shape (7,).
        t0_s: the clock at the start [s].
        directional: the direction-dependent model, if calibrated (None: the one-curve model alone).
        sensor_frame: the frame of the fitted sensor's samples (None: no sensor).
        settings: the estimate's tunables.
    """

    def __init__(
        self,
        robot: RobotModel,
        q0: FloatArray,
        t0_s: float = 0.0,
        directional: DirectionalSnakeModel | None = None,
        sensor_frame: str | None = None,
        settings: FeedbackSettings | None = None,
    ) -> None:
        if sensor_frame is not None and sensor_frame not in SENSOR_FRAMES:
            raise FeedbackError(f"sensor frame must be one of {', '.join(SENSOR_FRAMES)}, got {sensor_frame!r}")
        self.robot = robot
        self.snake: SnakeModel = robot.snake
        self.settings = s = settings or FeedbackSettings()
        self.frame = sensor_frame
        taus = s.time_constant_s if directional is None else s.model_time_constant_s
        self.tau_s = taus[0 if sensor_frame == "snakebase" else 1]
        self.cable = None if directional is None else CableHysteresis(directional.hysteresis, float(q0[6]))
        self.counts = FeedbackCounts()
        self.estimate = np.zeros(3)  # δ̂ in the sensor's frame
        self._applied = np.zeros(3)  # the sensor part as applied (rate limited), in the sensor's frame
        self._history: deque[tuple[float, FloatArray]] = deque(maxlen=512)
        self._last_accepted_s = t0_s
        self._last_sample_s: float | None = None
        self._acquiring: list[FloatArray] = []
        self._rejected: list[FloatArray] = []
        self._t_s = t0_s
        self.offset_m = np.zeros(3)
        self.state = (
            "none" if directional is None and sensor_frame is None else ("model" if sensor_frame is None else "stale")
        )
        self.message = ""
        self.update(t0_s, q0, ())

    # ------------------------------------------------------------------------------------------
    def update(self, t_s: float, q: FloatArray, samples: Sequence[TipSample]) -> FloatArray:
        """The correction for the period at ``t_s`` with the measured ``q`` (shape (7,)) and the
        samples delivered since the last period. Returns ``δ`` [m] (controller frame), shape (3,)."""
        q = np.asarray(q, dtype=float)
        zs, os_, Rf, pf = ur5.fk_scalar(q)
        R = np.array(Rf).reshape(3, 3)
        q_sdm = float(q[6])
        ff_base = np.zeros(3)
        if self.cable is not None:
            q_bend = self.cable.update(q_sdm)
            ff_base = self.snake.tip_vector(q_bend) - self.snake.tip_vector(q_sdm)
        dt = max(t_s - self._t_s, 0.0)
        self._t_s = t_s
        if self.frame is not None:
            base_pred = self.snake.tip_vector(q_sdm) + ff_base
            if self.frame == "snakebase":
                pred = base_pred
            else:
                o = self.robot.tool.offset
                p0 = np.array(pf) if o is None else np.array(pf) + R @ np.array(o)
                pb = p0 + R[:, 2] * self.robot.tool.flange_to_snakebase_m
                pred = pb + R @ base_pred
            self._history.append((t_s, pred))
            for smp in samples:
                self._take(smp)
            self._settle(t_s, dt)
            offset = R @ ff_base + (R @ self._applied if self.frame == "snakebase" else self._applied)
        else:
            offset = R @ ff_base
            self.state = "model" if self.cable is not None else "none"
            self.message = "direction-dependent snake model" if self.cable is not None else ""
        self.offset_m = offset
        return offset

    def _predicted(self, stamp_s: float) -> FloatArray | None:
        """The tip predicted at ``stamp_s`` (linear between periods); None if older than the history."""
        h = self._history
        if not h or stamp_s < h[0][0] - 1e-9:
            return None
        if stamp_s >= h[-1][0]:
            return h[-1][1]
        for i in range(len(h) - 1, 0, -1):
            t0, p0 = h[i - 1]
            t1, p1 = h[i]
            if t0 <= stamp_s <= t1:
                w = 0.0 if t1 <= t0 else (stamp_s - t0) / (t1 - t0)
                return p0 + w * (p1 - p0)
        return h[0][1]

    def _take(self, smp: TipSample) -> None:
        c = self.counts
        c.received += 1
        if smp.frame != self.frame:
            raise FeedbackError(f"a sample in the {smp.frame!r} frame, but the sensor reports in {self.frame!r}")
        pred = self._predicted(smp.stamp_s)
        if pred is None:
            c.too_old += 1
            return
        resid = np.asarray(smp.p_m, dtype=float) - pred  # the model's error at the sample's time
        if not np.all(np.isfinite(resid)):
            c.rejected += 1
            return
        s = self.settings
        if len(self._acquiring) < s.acquire_samples and c.accepted < s.acquire_samples:
            self._acquiring.append(resid)
            if len(self._acquiring) == s.acquire_samples:
                start = np.median(np.array(self._acquiring), axis=0)
                if float(np.linalg.norm(start)) <= s.offset_max_m:
                    self.estimate = start
                    c.accepted += s.acquire_samples
                    self._last_accepted_s = smp.stamp_s
                    self._last_sample_s = smp.stamp_s
                else:
                    c.rejected += s.acquire_samples
                self._acquiring = []
            return
        innov = resid - self.estimate
        if float(np.linalg.norm(innov)) > s.gate_m or float(np.linalg.norm(resid)) > s.offset_max_m:
            c.rejected += 1
            self._rejected.append(resid)
            if len(self._rejected) >= s.reacquire_after:
                start = np.median(np.array(self._rejected), axis=0)
                self._rejected = []
                if float(np.linalg.norm(start)) <= s.offset_max_m:
                    c.reacquired += 1
                    self.estimate = start
                    self._last_accepted_s = smp.stamp_s
                    self._last_sample_s = smp.stamp_s
            return
        self._rejected = []
        gap = smp.stamp_s - (self._last_sample_s if self._last_sample_s is not None else smp.stamp_s)
        alpha = 1.0 - math.exp(-max(gap, 1e-4) / self.tau_s)
        self.estimate = self.estimate + alpha * innov
        self._last_sample_s = smp.stamp_s
        self._last_accepted_s = smp.stamp_s
        c.accepted += 1

    def _settle(self, t_s: float, dt: float) -> None:
        """The state, the fallback when samples stop, and the rate-limited applied offset."""
        s = self.settings
        silent = t_s - self._last_accepted_s
        if silent > s.timeout_s:
            self.counts.stale_periods += 1
            n = float(np.linalg.norm(self.estimate))
            step = s.fallback_speed_m_s * dt
            self.estimate = np.zeros(3) if n <= step else self.estimate * (1.0 - step / n)
            self._last_sample_s = None
            self.state = "stale"
            self.message = f"tip sensor: no sample for {silent:.2f} s: model only"
        else:
            self.state = "sensor"
            self.message = f"tip sensor ({self.frame}): offset {float(np.linalg.norm(self._applied)) * 1e3:.2f} mm"
        d = self.estimate - self._applied
        n = float(np.linalg.norm(d))
        step = s.offset_speed_max_m_s * dt
        self._applied = self.estimate.copy() if n <= step else self._applied + d * (step / n)
