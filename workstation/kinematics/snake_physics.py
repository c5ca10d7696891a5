"""Pseudo-rigid-body model of the notched nitinol tube: the simulated physical snake (the plant).

The controller never sees this module (it knows ``snake.SnakeModel`` only); the plant makes the
characterization data and plays the physical snake in simulation. ``N`` revolute notch joints
about +y at ``s_i = (i − ½) L / N``; one cable at offset ``r_c`` whose tension decays along the
channel by capstan friction, so distal joints bend less (not a constant-curvature arc):

    T_i = T_0 · exp(−μ Σ_{j<i} θ_j),   k_i θ_i = r_c T_i,   k_i = k̄ (1 + g (s_i / L − ½))
    q_sdm(T_0) = r_c Σ θ_i(T_0) + T_0 / k_cable          (take-up + cable stretch)
    p_tip = Σ_m ℓ_m (sin φ_m, 0, cos φ_m)                  (φ_m: angle after joint m)

``q_sdm(T_0)`` is increasing and concave, solved by safeguarded Newton warm-started from the last
solution. Metres, radians, newtons. Derivation: ``docs/kinematics.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workstation.core import FloatArray

#: Accepted excursion outside ``[0, q_max]`` [m] (round-off from callers); clamped.
Q_TOLERANCE_M = 1e-9
#: Newton stopping criterion on the cable-displacement residual [m].
_Q_RESIDUAL_TOL_M = 1e-13
_MAX_ITERATIONS = 60


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the notched tube and its cable.

    The defaults give a total bend of ≈ 100° at ``q_sdm = 9 mm`` with a proximal cable
    tension of ≈ 8 N; the most distal joint then bends ≈ 0.59× as much as the most proximal.

    Attributes:
        n_joints: number of notch joints N (BIGSS SDM: 27).
        length_m: flexible length L [m].
        cable_offset_m: cable offset r_c from the neutral axis [m]. The neutral axis of a
            deeply notched tube lies in the thin backbone strip opposite the notches, so r_c
            can exceed the tube radius (3 mm): 4.2 mm.
        joint_stiffness_mean_nm_per_rad: mean joint bending stiffness k̄ [N·m/rad].
        stiffness_gradient: relative stiffness change g from base to tip (shallower notches
            distally: k_N / k_1 ≈ (1 + g/2) / (1 − g/2)) [-].
        friction_coeff_per_rad: capstan friction coefficient μ [1/rad].
        cable_stiffness_n_per_m: axial stiffness k_cable of cable and sheath [N/m].
        q_max_m: cable displacement range upper limit [m] (report eq. 9).
    """

    n_joints: int = 27
    length_m: float = 0.035
    cable_offset_m: float = 0.0042
    joint_stiffness_mean_nm_per_rad: float = 0.42
    stiffness_gradient: float = 0.10
    friction_coeff_per_rad: float = 0.25
    cable_stiffness_n_per_m: float = 5000.0
    q_max_m: float = 0.009

    def __post_init__(self) -> None:
        if self.n_joints < 1:
            raise ValueError(f"n_joints must be >= 1, got {self.n_joints}")
        positive = {
            "length_m": self.length_m,
            "cable_offset_m": self.cable_offset_m,
            "joint_stiffness_mean_nm_per_rad": self.joint_stiffness_mean_nm_per_rad,
            "cable_stiffness_n_per_m": self.cable_stiffness_n_per_m,
            "q_max_m": self.q_max_m,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        mu = self.friction_coeff_per_rad
        if not (math.isfinite(mu) and mu >= 0):
            raise ValueError(f"friction_coeff_per_rad must be finite and >= 0, got {mu!r}")
        if not (math.isfinite(self.stiffness_gradient) and abs(self.stiffness_gradient) < 2.0):
            raise ValueError(f"stiffness_gradient must be finite with |g| < 2, got {self.stiffness_gradient!r}")


def _rot_y(angle_rad: float, origin: tuple[float, float, float]) -> FloatArray:
    """Homogeneous transform: rotation about +y by ``angle_rad``, translation ``origin``."""
    c = math.cos(angle_rad)
    s = math.sin(angle_rad)
    return np.array(
        [
            [c, 0.0, s, origin[0]],
            [0.0, 1.0, 0.0, origin[1]],
            [-s, 0.0, c, origin[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


class SnakePlant:
    """The physical snake: cable displacement → joint angles → backbone and tip.

    Not thread-safe in the sense that concurrent calls share the warm-start hint; results are
    unaffected (the hint only changes the Newton starting point).
    """

    def __init__(self, params: PlantParams = PlantParams()) -> None:  # noqa: B008
        self.params = params
        n = params.n_joints
        h = params.length_m / n
        #: Arc length of each joint from the base [m]. Shape (N,).
        self.joint_arc_m = np.array([(i + 0.5) * h for i in range(n)])
        #: Joint stiffness k_i [N·m/rad]. Shape (N,).
        self.joint_stiffness_nm_per_rad = np.array(
            [
                params.joint_stiffness_mean_nm_per_rad * (1.0 + params.stiffness_gradient * (s / params.length_m - 0.5))
                for s in self.joint_arc_m
            ]
        )
        #: Link lengths ℓ_0..ℓ_N [m]: base→joint 1, joint i→i+1, joint N→tip. Shape (N+1,).
        self.link_lengths_m = np.array([h / 2.0] + [h] * (n - 1) + [h / 2.0])
        # Hot-path constants as plain floats.
        self._rc = params.cable_offset_m
        self._mu = params.friction_coeff_per_rad
        self._inv_kc = 1.0 / params.cable_stiffness_n_per_m
        self._compliance = [self._rc / k for k in self.joint_stiffness_nm_per_rad.tolist()]
        self._h = h
        self._q_max = params.q_max_m
        self._warm_q = 0.0
        self._warm_t = 0.0

    # -- validation ----------------------------------------------------------------------------
    def _check_q(self, q_sdm_m: float) -> float:
        try:
            q = float(q_sdm_m)
        except (TypeError, ValueError):
            raise ValueError(f"q_sdm_m must be a number, got {q_sdm_m!r}") from None
        if not math.isfinite(q) or q < -Q_TOLERANCE_M or q > self._q_max + Q_TOLERANCE_M:
            raise ValueError(f"q_sdm_m must be finite and within [0, {self._q_max}] m, got {q!r}")
        return min(max(q, 0.0), self._q_max)

    # -- statics -------------------------------------------------------------------------------
    def _angles_for_tension(self, t0: float) -> tuple[list[float], float, float]:
        """Joint angles θ_i(T_0), total bend Φ_{N+1} and its derivative dΦ/dT_0 [rad/N]."""
        mu = self._mu
        phi = 0.0
        dphi = 0.0
        angles = []
        for c in self._compliance:
            e = c * math.exp(-mu * phi)
            th = e * t0
            dphi += e * (1.0 - mu * t0 * dphi)
            phi += th
            angles.append(th)
        return angles, phi, dphi

    def _solve(self, q: float) -> tuple[float, list[float]]:
        """Proximal tension T_0 [N] and joint angles [rad] for a validated ``q`` [m]."""
        if q <= 0.0:
            return 0.0, [0.0] * len(self._compliance)
        rc = self._rc
        inv_kc = self._inv_kc
        lo = 0.0
        hi = q / inv_kc
        if self._warm_q > 0.0:
            t = self._warm_t * q / self._warm_q
        else:
            # Linearized (frictionless) compliance: a lower bound of the root (concavity).
            t = q / (rc * sum(self._compliance) + inv_kc)
        angles: list[float] = []
        for _ in range(_MAX_ITERATIONS):
            if not lo < t < hi:
                t = 0.5 * (lo + hi)
            angles, phi, dphi = self._angles_for_tension(t)
            f = rc * phi + t * inv_kc - q
            if abs(f) < _Q_RESIDUAL_TOL_M:
                break
            if f < 0.0:
                lo = t
            else:
                hi = t
            t -= f / (rc * dphi + inv_kc)
        else:  # pragma: no cover - Newton+bisection always converges for valid params
            raise RuntimeError(f"snake plant statics did not converge for q_sdm_m={q!r}")
        self._warm_q = q
        self._warm_t = t
        return t, angles

    def cable_tension(self, q_sdm_m: float) -> float:
        """Proximal cable tension T_0 [N] at cable displacement ``q_sdm_m`` [m]."""
        return self._solve(self._check_q(q_sdm_m))[0]

    def joint_angles(self, q_sdm_m: float) -> FloatArray:
        """Joint angles θ_1..θ_N [rad], proximal first. Shape (N,) = (27,) by default."""
        return np.array(self._solve(self._check_q(q_sdm_m))[1])

    def total_bend(self, q_sdm_m: float) -> float:
        """Tip orientation angle Σ θ_i [rad] about +y (0 = straight)."""
        return math.fsum(self._solve(self._check_q(q_sdm_m))[1])

    # -- kinematics ----------------------------------------------------------------------------
    def tip(self, q_sdm_m: float) -> FloatArray:
        """Tip position ``p_base_tip`` [m] in the snake base frame. Shape (3,), y = 0."""
        _, angles = self._solve(self._check_q(q_sdm_m))
        h = self._h
        half = 0.5 * h
        x = 0.0
        z = half
        phi = 0.0
        last = len(angles) - 1
        for i, th in enumerate(angles):
            phi += th
            ell = half if i == last else h
            x += ell * math.sin(phi)
            z += ell * math.cos(phi)
        return np.array([x, 0.0, z])

    def tips(self, q_sdm_m: FloatArray) -> FloatArray:
        """``tip`` of many cable values at once [m]: the same statics and stopping rule, Newton run on
        all of them together (from the frictionless lower bound; no warm start). Shape (N, 3).

        Args:
            q_sdm_m: cable displacements [m], each finite and within [0, q_max] (± ``Q_TOLERANCE_M``).
                Shape (N,).
        """
        q = np.asarray(q_sdm_m, dtype=float)
        if q.ndim != 1 or not np.all(np.isfinite(q)):
            raise ValueError(f"q_sdm_m must be a 1-D array of finite numbers, got shape {q.shape}")
        if np.any(q < -Q_TOLERANCE_M) or np.any(q > self._q_max + Q_TOLERANCE_M):
            raise ValueError(f"q_sdm_m must be within [0, {self._q_max}] m, got {q.min()!r} .. {q.max()!r}")
        q = np.clip(q, 0.0, self._q_max)
        rc, mu, inv_kc = self._rc, self._mu, self._inv_kc
        comp = self._compliance
        n = len(comp)
        bent = q > 0.0
        lo = np.zeros_like(q)
        hi = q / inv_kc
        t = q / (rc * sum(comp) + inv_kc)
        angles = np.zeros((n, len(q)))
        todo = bent.copy()
        for _ in range(_MAX_ITERATIONS):
            if not todo.any():
                break
            idx = np.flatnonzero(todo)
            tt = t[idx]
            out = (tt <= lo[idx]) | (tt >= hi[idx])
            tt = np.where(out, 0.5 * (lo[idx] + hi[idx]), tt)
            phi = np.zeros_like(tt)
            dphi = np.zeros_like(tt)
            for i, c in enumerate(comp):
                e = c * np.exp(-mu * phi)
                th = e * tt
                dphi = dphi + e * (1.0 - mu * tt * dphi)
                phi = phi + th
                angles[i, idx] = th
            f = rc * phi + tt * inv_kc - q[idx]
            done = np.abs(f) < _Q_RESIDUAL_TOL_M
            lo[idx] = np.where(~done & (f < 0.0), tt, lo[idx])
            hi[idx] = np.where(~done & (f >= 0.0), tt, hi[idx])
            t[idx] = np.where(done, tt, tt - f / (rc * dphi + inv_kc))
            todo[idx[done]] = False
        else:  # pragma: no cover - Newton+bisection always converges for valid params
            raise RuntimeError("snake plant statics did not converge")
        h = self._h
        half = 0.5 * h
        x = np.zeros_like(q)
        z = np.full_like(q, half)
        phi = np.zeros_like(q)
        for i in range(n):
            phi = phi + angles[i]
            ell = half if i == n - 1 else h
            x = x + ell * np.sin(phi)
            z = z + ell * np.cos(phi)
        return np.column_stack((x, np.zeros_like(q), z))

    def backbone(self, q_sdm_m: float) -> FloatArray:
        """Frames along the backbone, ``T_base_k`` (4×4). Shape (N+2, 4, 4) = (29, 4, 4).

        Index 0 is the base (identity); index k = 1..N is joint k: origin at the notch centre
        on the neutral axis, rotated about +y by φ_k = θ_1 + … + θ_k (its z axis along the
        outgoing link); index N+1 is the tip (same orientation as joint N, offset ``h/2``
        along its z axis).
        """
        _, angles = self._solve(self._check_q(q_sdm_m))
        lengths = self.link_lengths_m.tolist()
        frames = np.empty((len(angles) + 2, 4, 4))
        frames[0] = np.eye(4)
        x = 0.0
        z = 0.0
        phi = 0.0
        for k in range(len(angles) + 1):
            ell = lengths[k]
            x += ell * math.sin(phi)
            z += ell * math.cos(phi)
            if k < len(angles):
                phi += angles[k]
            frames[k + 1] = _rot_y(phi, (x, 0.0, z))
        return frames
