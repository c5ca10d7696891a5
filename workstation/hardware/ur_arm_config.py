"""``UrArmConfig``: the ur_rtde arm driver's settings (the ``[arm]`` table of ``hardware.toml``).

Each tolerance and timeout has a physical bound, so a config cannot switch a check off: the
first-target and enable tolerance ``Q_TOLERANCE_MAX_RAD``, the longest trusted silence of the
RTDE stream ``LOST_AFTER_MAX_S`` and of the robot-side watchdog ``SILENCE_MAX_S``. The stream is
judged by time: a package more than ``LATE_PERIODS`` periods old is *late* (counted), a stream
silent for ``lost_after_s`` is *lost* (FAULT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Q_TOLERANCE_MAX_RAD = 0.05
"""Largest ``q_tolerance_rad`` [rad] (≈ 2.9°, 40 mm at the UR5's 0.85 m reach: a model that far
off is not the robot, and no servo should jump that far in one period)."""

SILENCE_MAX_S = 0.5
"""Longest silence [s] of the workstation's input the robot-side watchdog may allow (``1 / watchdog_min_hz``)."""

LOST_AFTER_MAX_S = 0.1
"""Longest ``lost_after_s`` [s]: the loop commands from the newest measured state, so this is how
long the arm may move unseen (at the tip speed limit of 5 mm/s, 0.5 mm: the order of the RCM's ε)."""

LATE_PERIODS = 2.0
"""The newest RTDE package older than this many stream periods is *late*: at least one was missed."""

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
        lost_after_s: the RTDE stream silent for longer than this is a lost link (FAULT) [s], in
            (2 periods, ``LOST_AFTER_MAX_S``]. Shorter silences are *late* packages: counted
            (``UrRtdeArm.late_count``, ``gap_max_s``), not a fault; the robot-side watchdog stays
            the backstop. The default (50 ms, 25 periods at 500 Hz) holds on a busy ordinary PC.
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
    lost_after_s: float = 0.05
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
        lo = LATE_PERIODS / self.rate_hz
        la = self.lost_after_s
        if (
            isinstance(la, bool)
            or not isinstance(la, int | float)
            or not (math.isfinite(la) and lo < la <= LOST_AFTER_MAX_S)
        ):
            raise ValueError(
                f"lost_after_s must be in ({lo:g}, {LOST_AFTER_MAX_S:g}] s (above {LATE_PERIODS:g} periods; at most "
                f"{LOST_AFTER_MAX_S:g} s of motion unseen), got {la!r}"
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

    @property
    def late_after_s(self) -> float:
        """The newest package older than this is late [s] (``LATE_PERIODS`` periods)."""
        return LATE_PERIODS * self.period_s
