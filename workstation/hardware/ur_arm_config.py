"""``UrArmConfig``: the ur_rtde arm driver's settings (the ``[arm]`` table of ``hardware.toml``)."""

from __future__ import annotations

import math
from dataclasses import dataclass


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
            In (0, rate_hz]. While the link is READY (not streaming) the driver's keep-alive thread
            kicks it every two periods; while MOVING only ``command()`` does, so a stalled loop
            trips it.
        stale_periods: FAULT when no RTDE package arrived for this many control periods (≥ 1).
        connect_timeout_s: bound on the reachability probe and the dashboard connect [s] (> 0).
        q_tolerance_rad: the largest |actual_q − model q| per joint that still allows enabling
            motion, and the largest jump of the first servoJ target from actual_q [rad] (> 0).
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
        if not (0 < self.watchdog_min_hz <= self.rate_hz):
            raise ValueError(f"watchdog_min_hz must be in (0, rate_hz={self.rate_hz}] Hz, got {self.watchdog_min_hz!r}")
        if isinstance(self.stale_periods, bool) or not isinstance(self.stale_periods, int) or self.stale_periods < 1:
            raise ValueError(f"stale_periods must be an integer ≥ 1, got {self.stale_periods!r}")
        if not (math.isfinite(self.connect_timeout_s) and self.connect_timeout_s > 0):
            raise ValueError(f"connect_timeout_s must be a positive number of seconds, got {self.connect_timeout_s!r}")
        if not (math.isfinite(self.q_tolerance_rad) and self.q_tolerance_rad > 0):
            raise ValueError(f"q_tolerance_rad must be a positive angle [rad], got {self.q_tolerance_rad!r}")
        rt = self.rt_priority
        if isinstance(rt, bool) or not isinstance(rt, int) or not 0 <= rt <= 99:
            raise ValueError(f"rt_priority must be an integer in 0..99 (0 = off), got {self.rt_priority!r}")

    @property
    def period_s(self) -> float:
        """Control period = servoJ ``dt`` [s]."""
        return 1.0 / self.rate_hz
