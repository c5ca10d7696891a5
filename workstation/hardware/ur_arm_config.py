"""``UrArmConfig``: the ur_rtde arm driver's settings (the ``[arm]`` table of ``hardware.toml``).

Each tolerance and timeout has a physical bound, so a config cannot switch a check off: the
first-target and enable tolerance ``Q_TOLERANCE_MAX_RAD``, the longest trusted silence of the
RTDE stream and of the robot-side watchdog ``SILENCE_MAX_S``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Q_TOLERANCE_MAX_RAD = 0.05
"""Largest ``q_tolerance_rad`` [rad] (≈ 2.9°, 40 mm at the UR5's 0.85 m reach: a model that far
off is not the robot, and no servo should jump that far in one period)."""

SILENCE_MAX_S = 0.5
"""Longest silence [s] a config may allow: ``stale_periods`` periods and ``1 / watchdog_min_hz``."""

CONNECT_TIMEOUT_MAX_S = 60.0
"""Longest ``connect_timeout_s`` [s]: a handshake that blocks longer is a hang."""


@dataclass(frozen=True, slots=True)
class UrArmConfig:
    """Settings of ``UrRtdeArm``, checked on construction (``ValueError`` names the field).

    Attributes:
        host: the controller's address (IPv4 or name).
        rate_hz: control rate [Hz]: 125 (CB3) or 500 (e-Series only). ``dt`` of servoJ = 1 / rate.
        lookahead_time_s: servoJ lookahead time [s], in [0.03, 0.2] (smooths the trajectory; adds lag).
        gain: servoJ proportional gain, in [100, 2000].
        watchdog_min_hz: the robot-side RTDE watchdog's minimum input rate [Hz]: the controller stops
            the control script (and so the arm) when no input arrives for 1 / watchdog_min_hz [s].
            In [1 / ``SILENCE_MAX_S``, rate_hz]. While the link is READY (not streaming) the driver's keep-alive thread
            kicks it every two periods; while MOVING only ``command()`` does, so a stalled loop
            trips it.
        stale_periods: FAULT when no RTDE package arrived for this many control periods (≥ 1, and
            at most ``SILENCE_MAX_S`` long).
        connect_timeout_s: bound on the reachability probe and the dashboard connect [s], in
            (0, ``CONNECT_TIMEOUT_MAX_S``].
        q_tolerance_rad: the largest |actual_q − model q| per joint that still allows enabling
            motion, and the largest jump of the first servoJ target from actual_q [rad], in
            (0, ``Q_TOLERANCE_MAX_RAD``].
        rt_priority: if > 0, ur_rtde's receive threads run under SCHED_FIFO at this priority
            (1–99): ``connect()`` raises the calling thread's policy while it constructs the
            interfaces, whose threads inherit it, then restores it. Needs CAP_SYS_NICE; without
            it the driver carries on at normal priority (``rt_active`` says which). On a loaded
            PC a normal-priority receive thread can fall several periods behind, which the
            staleness check then reports as a fault.
    """

    host: str
    rate_hz: float = 500.0
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    watchdog_min_hz: float = 10.0
    stale_periods: int = 2
    connect_timeout_s: float = 5.0
    q_tolerance_rad: float = 0.01
    rt_priority: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"host must be a non-empty address, got {self.host!r}")
        if self.rate_hz not in (125, 500):
            raise ValueError(f"rate_hz must be 125 (CB3) or 500 (e-Series), got {self.rate_hz!r}")
        if not (0.03 <= self.lookahead_time_s <= 0.2):
            raise ValueError(f"lookahead_time_s must be in [0.03, 0.2] s, got {self.lookahead_time_s!r}")
        if not (100 <= self.gain <= 2000):
            raise ValueError(f"gain must be in [100, 2000], got {self.gain!r}")
        min_hz = 1.0 / SILENCE_MAX_S
        if not (min_hz <= self.watchdog_min_hz <= self.rate_hz):
            raise ValueError(
                f"watchdog_min_hz must be in [{min_hz:g}, rate_hz={self.rate_hz:g}] Hz (the robot stops after "
                f"at most {SILENCE_MAX_S:g} s without input), got {self.watchdog_min_hz!r}"
            )
        most = int(SILENCE_MAX_S * self.rate_hz + 1e-9)
        sp = self.stale_periods
        if isinstance(sp, bool) or not isinstance(sp, int) or not 1 <= sp <= most:
            raise ValueError(
                f"stale_periods must be an integer in 1..{most} (at most {SILENCE_MAX_S:g} s at {self.rate_hz:g} Hz), "
                f"got {sp!r}"
            )
        if not (math.isfinite(self.connect_timeout_s) and 0 < self.connect_timeout_s <= CONNECT_TIMEOUT_MAX_S):
            raise ValueError(
                f"connect_timeout_s must be in (0, {CONNECT_TIMEOUT_MAX_S:g}] s, got {self.connect_timeout_s!r}"
            )
        if not (math.isfinite(self.q_tolerance_rad) and 0 < self.q_tolerance_rad <= Q_TOLERANCE_MAX_RAD):
            raise ValueError(
                f"q_tolerance_rad must be in (0, {Q_TOLERANCE_MAX_RAD:g}] rad, got {self.q_tolerance_rad!r}"
            )
        rt = self.rt_priority
        if isinstance(rt, bool) or not isinstance(rt, int) or not 0 <= rt <= 99:
            raise ValueError(f"rt_priority must be an integer in 0..99 (0 = off), got {self.rt_priority!r}")

    @property
    def period_s(self) -> float:
        """Control period = servoJ ``dt`` [s]."""
        return 1.0 / self.rate_hz
