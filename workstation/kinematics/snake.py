"""The report's data-fitted snake model (report eq. 3–4), the only snake the controller knows.

In the snake base frame (z along the shaft, x in the bending plane), with
``t = 1 − q_sdm / q_max`` (``q_sdm = 0`` ↔ straight; ``l_hat = (1 + t) / 2``):

    p_x = B_n(t) = Σ_{k=0..n} β_k · C(n, k) · t^k · (1 − t)^(n−k),   p_y = 0
    p_z = Σ_{i=1..3} a_i · sin(b_i · p_x + c_i)

β_k and a_i in metres, b_i in rad/m, c_i in rad; ``dp/dq_sdm`` by the chain rule
(``dt/dq = −1 / q_max``). The physical plant is ``snake_physics``; the derivation is in
``docs/kinematics.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workstation.core import FloatArray
from workstation.kinematics.hysteresis import HysteresisParams

#: Cable range [m] (report eq. 9).
Q_SDM_MAX_M = 0.009
#: Length of the flexible part [m].
SNAKE_LENGTH_M = 0.035

MODEL_KIND = "bernstein-sines"


class SnakeModelError(ValueError):
    """A snake model file or its parameters are unusable."""


@dataclass(frozen=True)
class SnakeModel:
    """Fitted tip model ``q_sdm ↦ p_base_tip``.

    Attributes:
        beta_m: Bernstein coefficients β_0..β_n [m]; ``n = len(beta_m) − 1``.
        sines: ``(a_i [m], b_i [rad/m], c_i [rad])`` for i = 1..3.
        q_max_m: cable displacement at ``l_hat = 0.5`` [m].
        length_m: length of the flexible part [m] (for display and checks).
        meta: provenance and fit figures, kept verbatim in the JSON file.
    """

    beta_m: tuple[float, ...]
    sines: tuple[tuple[float, float, float], ...]
    q_max_m: float = Q_SDM_MAX_M
    length_m: float = SNAKE_LENGTH_M
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if len(self.beta_m) < 2:
            raise SnakeModelError(f"beta_m needs at least 2 coefficients, got {len(self.beta_m)}")
        if len(self.sines) < 1:
            raise SnakeModelError("sines needs at least one (a, b, c) triple")
        values = [*self.beta_m, *(v for s in self.sines for v in s), self.q_max_m, self.length_m]
        if not all(math.isfinite(v) for v in values):
            raise SnakeModelError("snake model parameters must be finite numbers")
        if self.q_max_m <= 0:
            raise SnakeModelError(f"q_max_m must be > 0, got {self.q_max_m}")
        n = len(self.beta_m) - 1
        # Binomial-weighted coefficients, precomputed for the hot path.
        w = tuple(math.comb(n, k) * b for k, b in enumerate(self.beta_m))
        dbeta = [self.beta_m[k + 1] - self.beta_m[k] for k in range(n)]
        dw = tuple(n * math.comb(n - 1, k) * d for k, d in enumerate(dbeta))
        object.__setattr__(self, "_w", w)
        object.__setattr__(self, "_dw", dw)

    @property
    def weights(self) -> tuple[float, ...]:
        """``C(n, k) β_k`` [m], k = 0..n: the Bernstein sum's coefficients as ``tip`` uses them."""
        return self._w  # type: ignore[attr-defined]

    @property
    def derivative_weights(self) -> tuple[float, ...]:
        """``n C(n−1, k) (β_{k+1} − β_k)`` [m], k = 0..n−1: those of ``dB_n/dt``."""
        return self._dw  # type: ignore[attr-defined]

    @property
    def order(self) -> int:
        """Bernstein order n."""
        return len(self.beta_m) - 1

    @staticmethod
    def l_hat(q_sdm_m: float, q_max_m: float = Q_SDM_MAX_M) -> float:
        """Normalized string length ``l_hat = 1 − q_sdm / (2 q_max)`` (brief §3)."""
        return 1.0 - q_sdm_m / (2.0 * q_max_m)

    def tip(self, q_sdm_m: float) -> tuple[float, float, float, float]:
        """Tip position and its cable derivative in the snake base frame.

        Args:
            q_sdm_m: cable displacement [m].
        Returns:
            ``(p_x [m], p_z [m], dp_x/dq [m/m], dp_z/dq [m/m])``; ``p_y = 0``.
        """
        t = 1.0 - q_sdm_m / self.q_max_m
        s = 1.0 - t
        w: tuple[float, ...] = self._w  # type: ignore[attr-defined]
        dw: tuple[float, ...] = self._dw  # type: ignore[attr-defined]
        n = len(w) - 1
        # Horner-like evaluation of Σ w_k t^k s^(n−k).
        px = 0.0
        tk = 1.0
        for k in range(n + 1):
            px += w[k] * tk * s ** (n - k)
            tk *= t
        dpx_dt = 0.0
        tk = 1.0
        for k in range(n):
            dpx_dt += dw[k] * tk * s ** (n - 1 - k)
            tk *= t
        dpx = -dpx_dt / self.q_max_m
        pz = 0.0
        dpz_dpx = 0.0
        for a, b, c in self.sines:
            arg = b * px + c
            pz += a * math.sin(arg)
            dpz_dpx += a * b * math.cos(arg)
        return px, pz, dpx, dpz_dpx * dpx

    def tip_vector(self, q_sdm_m: float) -> FloatArray:
        """``p_base_tip`` [m]. Shape (3,)."""
        px, pz, _, _ = self.tip(q_sdm_m)
        return np.array([px, 0.0, pz])

    # -- persistence -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "model": MODEL_KIND,
            "units": "beta_m and a_m in m, b_rad_per_m in rad/m, c_rad in rad, q in m",
            "bernstein_argument": "t = 2*l_hat - 1 = 1 - q_sdm_m/q_max_m",
            "q_max_m": self.q_max_m,
            "length_m": self.length_m,
            "n": self.order,
            "beta_m": list(self.beta_m),
            "sines": [{"a_m": a, "b_rad_per_m": b, "c_rad": c} for a, b, c in self.sines],
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SnakeModel:
        if not isinstance(data, dict):
            raise SnakeModelError(f"snake model must be a JSON object, got {type(data).__name__}")
        if data.get("model") != MODEL_KIND:
            raise SnakeModelError(f"model: expected {MODEL_KIND!r}, got {data.get('model')!r}")
        try:
            beta = tuple(float(v) for v in data["beta_m"])
            sines = tuple((float(s["a_m"]), float(s["b_rad_per_m"]), float(s["c_rad"])) for s in data["sines"])
            return cls(
                beta_m=beta,
                sines=sines,
                q_max_m=float(data.get("q_max_m", Q_SDM_MAX_M)),
                length_m=float(data.get("length_m", SNAKE_LENGTH_M)),
                meta=dict(data.get("meta", {})),
            )
        except KeyError as exc:
            raise SnakeModelError(f"snake model is missing the field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise SnakeModelError(f"snake model has a malformed field: {exc}") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> SnakeModel:
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise SnakeModelError(f"snake model file not found: {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SnakeModelError(f"snake model {path} is not valid JSON: {exc}") from None
        except OSError as exc:
            raise SnakeModelError(f"cannot read snake model {path}: {exc}") from None
        return cls.from_dict(data)


#: The shipped calibration, fitted from ``assets/snake/characterization.csv``.
DEFAULT_MODEL_PATH = Path(__file__).resolve().parents[2] / "assets" / "snake" / "model.json"


def load_default() -> SnakeModel:
    """The shipped fitted model (``assets/snake/model.json``)."""
    return SnakeModel.load(DEFAULT_MODEL_PATH)


DIRECTIONAL_KIND = "bernstein-sines-hysteresis"


@dataclass(frozen=True)
class DirectionalSnakeModel:
    """A direction-dependent snake model: the fitted curve of the bend's cable coordinate and the
    cable's hysteresis (``hysteresis.CableHysteresis``: backlash, friction) before it.

    ``p_base_tip = curve(q_bend)``, ``q_bend = H(q_sdm history)``: loading, the tip lags the motor;
    unloading, it leads. The controller linearizes ``curve`` at the motor's ``q`` and corrects the
    tip it tracks by ``curve(q_bend) − curve(q)`` (``control.tip_feedback``).

    Attributes:
        curve: the one-curve model, in the bend's cable coordinate.
        hysteresis: the fitted backlash, friction width and transition [m].
        meta: provenance and fit figures.
    """

    curve: SnakeModel
    hysteresis: HysteresisParams
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict[str, Any]:
        h = self.hysteresis
        return {
            "model": DIRECTIONAL_KIND,
            "units": "m",
            "hysteresis": {"backlash_m": h.backlash_m, "hysteresis_m": h.hysteresis_m, "transition_m": h.transition_m},
            "curve": self.curve.to_dict(),
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DirectionalSnakeModel:
        if not isinstance(data, dict) or data.get("model") != DIRECTIONAL_KIND:
            raise SnakeModelError(f"model: expected {DIRECTIONAL_KIND!r}, got {data.get('model')!r}")
        curve = SnakeModel.from_dict(data.get("curve"))  # type: ignore[arg-type]
        try:
            h = data["hysteresis"]
            hyst = HysteresisParams(
                float(h["backlash_m"]), float(h["hysteresis_m"]), float(h["transition_m"]), curve.q_max_m
            )
        except KeyError as exc:
            raise SnakeModelError(f"snake model is missing the field hysteresis.{exc.args[0]}") from None
        except (TypeError, ValueError) as exc:
            raise SnakeModelError(f"snake model has a malformed hysteresis: {exc}") from None
        return cls(curve, hyst, dict(data.get("meta", {})))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def load_snake_model(path: str | Path) -> SnakeModel | DirectionalSnakeModel:
    """A model file as written by ``workstation calibrate``: the one-curve or the direction-dependent model."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SnakeModelError(f"snake model file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SnakeModelError(f"snake model {path} is not valid JSON: {exc}") from None
    except OSError as exc:
        raise SnakeModelError(f"cannot read snake model {path}: {exc}") from None
    if isinstance(data, dict) and data.get("model") == DIRECTIONAL_KIND:
        return DirectionalSnakeModel.from_dict(data)
    return SnakeModel.from_dict(data)
