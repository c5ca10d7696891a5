"""Posture: a gentle pull of the cable toward a preferred value and of the RCM toward mid-shaft.

With ``q_sdm = q[6]`` the cable [m], ``s`` the arc length of the shaft point closest to the RCM
[m], ``k`` the rate [1/s], ``dt`` the period [s] and ``clip_v`` the clip to ``±v_max dt``:

    f(Δq) = w_p² (Δq_sdm − clip_v(k dt (q_pref − q_sdm)))² + w_p² ((∂s/∂q) Δq − clip_v(k dt (s_mid − s)))².

It keeps the snake off the straight pose, where bending has no first-order effect on the tip's
distance from the RCM, and the RCM off the shaft's ends. With the tip task weighted 1, it acts
mostly in the null space of the tip.
"""

from __future__ import annotations

import numpy as np

from workstation.control.linearization import StepContext
from workstation.control.tasks.base import TaskRows


class Posture:
    """Rows ``A = w_p [e_sdm; ∂s/∂q]`` [1 | m/rad, m/m], shape (2, 7); ``b = w_p (d_cable, d_shaft)`` [m].

    Args:
        weight: ``w_p`` [m of tip error per m of cable or shaft offset], ≥ 0.
        cable_preferred_m: ``q_pref``, the cable value pulled toward [m].
        shaft_middle_m: ``s_mid``, the arc length the RCM is pulled toward [m].
        gain_per_s: ``k`` [1/s], ≥ 0.
        speed_max_m_s: ``v_max``, cap on either pull [m/s], ≥ 0.
    """

    name = "posture"
    n_rows = 2

    def __init__(
        self,
        weight: float,
        cable_preferred_m: float,
        shaft_middle_m: float,
        gain_per_s: float,
        speed_max_m_s: float,
    ) -> None:
        if not (weight >= 0 and gain_per_s >= 0 and speed_max_m_s >= 0):
            raise ValueError(f"posture weight, gain and speed must be ≥ 0, got {weight}, {gain_per_s}, {speed_max_m_s}")
        self.weight = weight
        self.cable_preferred_m = cable_preferred_m
        self.shaft_middle_m = shaft_middle_m
        self.gain_per_s = gain_per_s
        self.speed_max_m_s = speed_max_m_s
        self._A = np.zeros((2, 7))
        self._A[0, 6] = weight
        self._A_shaft = self._A[1]
        self._b = np.zeros(2)
        self._rows = TaskRows(self._A, self._b)

    def rows(self, ctx: StepContext) -> TaskRows:
        wp = self.weight
        cp = ctx.closest
        k_dt = self.gain_per_s * ctx.dt_s
        v = self.speed_max_m_s * ctx.dt_s
        d_cable = min(max(k_dt * (self.cable_preferred_m - float(ctx.q[6])), -v), v)
        d_shaft = min(max(k_dt * (self.shaft_middle_m - cp.s), -v), v)
        np.multiply(wp, cp.ds_dq, self._A_shaft)
        b = self._b
        b[0] = wp * d_cable
        b[1] = wp * d_shaft
        return self._rows
