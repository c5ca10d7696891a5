"""The world: the true robot, tool, anatomy and tip sensor the controller's nominal models miss.

``WorldSpec`` names every error with its unit; ``World`` draws the random ones from its seed and
holds the truth (``docs/world.md``):

- the true arm: standard DH with each length ``d_i, a_i`` and angle ``α_i, θ⁰_i`` off by
  ``N(0, σ²)`` (``dh_error_m``, ``dh_error_rad``); its joints follow the command through a
  first-order lag ``τ q̇ = q_cmd − q`` and are measured with white noise;
- the true tool mount ``T_flange_tool = (Rot(rotation), offset)`` relative to the nominal;
- the registration: the true anatomy relative to the believed one,
  ``p_true = c + R (p − c) + o`` about the cup center ``c``;
- the snake's errors (``snake_world``) and the tip sensor (``TipSensor``).

``WorldPlant`` is a run's plant: the arm's servo state, the snake's cable state and the sensor,
advanced on an explicit clock (the simulation's periods or ``time.perf_counter`` in ``serve``).
Only the plant side (``simulate``'s plant, ``hardware.sim``) holds a world; the controller never does.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from workstation.core import FloatArray, TipSample
from workstation.kinematics import ur5
from workstation.kinematics.coupled import ToolGeometry
from workstation.kinematics.snake_world import SnakeErrors, WorldSnake

SENSOR_KINDS = ("none", "fbg", "em")
#: The frame each sensor kind reports in (``core.sensing``).
SENSOR_FRAME = {"fbg": "snakebase", "em": "anatomy"}


def rotation_from_rotvec_deg(rotation_deg: tuple[float, float, float] | FloatArray) -> FloatArray:
    """Rotation matrix of a rotation vector given in degrees (axis × angle; Rodrigues). Shape (3, 3)."""
    w = np.radians(np.asarray(rotation_deg, dtype=float))
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _vec3(v: Any, name: str) -> tuple[float, float, float]:
    a = tuple(float(x) for x in v)
    if len(a) != 3 or not all(math.isfinite(x) for x in a):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return a


@dataclass(frozen=True)
class ArmErrors:
    """The true UR5 against the nominal DH model.

    Attributes:
        lag_s: time constant τ of the first-order lag of the joints behind the command [s].
        joint_noise_rad: encoder noise on each measured joint, 1 σ, white [rad].
        dh_error_m: 1 σ of the error drawn for each DH length ``d_i``, ``a_i`` [m].
        dh_error_rad: 1 σ of the error drawn for each DH angle ``α_i`` and joint zero ``θ⁰_i`` [rad].
    """

    lag_s: float = 0.0
    joint_noise_rad: float = 0.0
    dh_error_m: float = 0.0
    dh_error_rad: float = 0.0

    def __post_init__(self) -> None:
        for name, hi in (("lag_s", 0.2), ("joint_noise_rad", 1e-3), ("dh_error_m", 5e-3), ("dh_error_rad", 0.02)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"{name} must be in [0, {hi}], got {v!r}")


@dataclass(frozen=True)
class RigidError:
    """A small rigid displacement: a rotation vector [deg], then an offset [m]."""

    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset_m", _vec3(self.offset_m, "offset_m"))
        object.__setattr__(self, "rotation_deg", _vec3(self.rotation_deg, "rotation_deg"))
        if float(np.linalg.norm(self.offset_m)) > 0.01:
            raise ValueError(f"offset_m must be within 10 mm, got {self.offset_m}")
        if float(np.linalg.norm(self.rotation_deg)) > 5.0:
            raise ValueError(f"rotation_deg must be within 5°, got {self.rotation_deg}")

    @property
    def R(self) -> FloatArray:
        """The rotation. Shape (3, 3)."""
        return rotation_from_rotvec_deg(self.rotation_deg)


@dataclass(frozen=True)
class SensorSpec:
    """The tip sensor fitted (``kind`` "none": no sensor).

    Attributes:
        kind: "none", "fbg" (tip in the snake base frame) or "em" (tip in the anatomy's frame).
        noise_m: white noise on each axis, 1 σ [m].
        rate_hz: sample rate [Hz].
        latency_s: from taking a sample to its delivery [s].
        outlier_rate: fraction of samples replaced by a gross error of 3–10 mm [-].
        stop_s: the sensor delivers nothing taken at or after this time [s] (None: never stops).
    """

    kind: str = "none"
    noise_m: float = 0.0
    rate_hz: float = 40.0
    latency_s: float = 0.0
    outlier_rate: float = 0.0
    stop_s: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ValueError(f"kind must be one of {', '.join(SENSOR_KINDS)}, got {self.kind!r}")
        checks = (
            ("noise_m", 0.0, 0.005),
            ("rate_hz", 1.0, 1000.0),
            ("latency_s", 0.0, 0.5),
            ("outlier_rate", 0.0, 0.5),
        )
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")
        if self.stop_s is not None and not (math.isfinite(self.stop_s) and self.stop_s >= 0):
            raise ValueError(f"stop_s must be a time >= 0 [s], got {self.stop_s!r}")

    @property
    def frame(self) -> str | None:
        """The frame the samples are in (None without a sensor)."""
        return SENSOR_FRAME.get(self.kind)


@dataclass(frozen=True)
class WorldSpec:
    """Every error of a world, by name and unit; the random ones (DH errors, noise) come from ``seed``."""

    seed: int = 0
    snake: SnakeErrors = field(default_factory=SnakeErrors)
    arm: ArmErrors = field(default_factory=ArmErrors)
    tool_mount: RigidError = field(default_factory=RigidError)
    registration: RigidError = field(default_factory=RigidError)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    name: str = "custom"

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain JSON values (the scenario's ``"world"`` object plus its name)."""
        return asdict(self)


#: The named preset ``"realistic"``: values like the published figures (``docs/world.md``), EM tracker.
REALISTIC = WorldSpec(
    seed=3,
    snake=SnakeErrors(hysteresis_m=0.0003, backlash_m=0.00015, stiffness_scale=0.95),
    arm=ArmErrors(lag_s=0.008, joint_noise_rad=1e-5, dh_error_m=0.0002, dh_error_rad=0.0003),
    tool_mount=RigidError((0.0003, -0.0002, 0.0004), (0.15, -0.1, 0.2)),
    registration=RigidError((-0.0004, 0.0003, 0.0002), (0.2, 0.3, -0.1)),
    sensor=SensorSpec("em", noise_m=0.00025, rate_hz=40.0, latency_s=0.02),
    name="realistic",
)
PRESETS = {"realistic": REALISTIC}


def random_world(seed: int, sensor: SensorSpec | None = None) -> WorldSpec:
    """A world with the ``realistic`` preset's spread, drawn from ``seed``: snake hysteresis
    0.2–0.4 mm, backlash 0.1–0.2 mm, stiffness ×0.92–1.08; lag 4–12 ms; DH σ as the preset;
    tool-mount and registration offsets and rotations of the preset's size in random directions."""
    rng = np.random.default_rng([seed, 14])

    def rigid(offset_norm: float, rotation_norm_deg: float) -> RigidError:
        o = rng.normal(size=3)
        r = rng.normal(size=3)
        return RigidError(
            tuple(o / np.linalg.norm(o) * offset_norm * rng.uniform(0.5, 1.5)),
            tuple(r / np.linalg.norm(r) * rotation_norm_deg * rng.uniform(0.5, 1.5)),
        )

    p = REALISTIC
    return WorldSpec(
        seed=seed,
        snake=SnakeErrors(
            hysteresis_m=float(rng.uniform(0.0002, 0.0004)),
            backlash_m=float(rng.uniform(0.0001, 0.0002)),
            stiffness_scale=float(rng.uniform(0.92, 1.08)),
        ),
        arm=ArmErrors(float(rng.uniform(0.004, 0.012)), p.arm.joint_noise_rad, p.arm.dh_error_m, p.arm.dh_error_rad),
        tool_mount=rigid(
            float(np.linalg.norm(p.tool_mount.offset_m)), float(np.linalg.norm(p.tool_mount.rotation_deg))
        ),
        registration=rigid(
            float(np.linalg.norm(p.registration.offset_m)), float(np.linalg.norm(p.registration.rotation_deg))
        ),
        sensor=p.sensor if sensor is None else sensor,
        name=f"random_{seed}",
    )


class TrueArm:
    """The true UR5 (DH parameters with the drawn errors) carrying the truly mounted tool.

    Args:
        errors: the arm's errors (σ of the draws).
        mount: the tool's true pose on the flange relative to the nominal.
        tool: the nominal tool geometry.
        rng: draws the DH errors.
    """

    def __init__(self, errors: ArmErrors, mount: RigidError, tool: ToolGeometry, rng: np.random.Generator) -> None:
        self.d_m = np.array(ur5.D_M) + rng.normal(0.0, errors.dh_error_m, 6)
        self.a_m = np.array(ur5.A_M) + rng.normal(0.0, errors.dh_error_m, 6)
        self.alpha_rad = np.array(ur5.ALPHA_RAD) + rng.normal(0.0, errors.dh_error_rad, 6)
        self.theta0_rad = rng.normal(0.0, errors.dh_error_rad, 6)
        self._links = list(
            zip(
                self.d_m.tolist(),
                self.a_m.tolist(),
                np.cos(self.alpha_rad).tolist(),
                np.sin(self.alpha_rad).tolist(),
                self.theta0_rad.tolist(),
                strict=True,
            )
        )
        R_m = mount.R
        o_m = np.asarray(mount.offset_m)
        #: The tool in the flange frame: shaft start, snake base, shaft axis, ``R_flange_snakebase``.
        self.p_flange_shaftstart = o_m + R_m[:, 2] * tool.actuation_len_m
        self.p_flange_snakebase = o_m + R_m[:, 2] * tool.flange_to_snakebase_m
        self.R_flange_snakebase = R_m

    def flange(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(R_world_flange, p_world_flange [m])`` of the true arm at joints ``q[:6]`` [rad]."""
        T = np.eye(4)
        for (d, a, ca, sa, th0), th in zip(self._links, np.asarray(q[:6], dtype=float).tolist(), strict=True):
            ct, st = math.cos(th + th0), math.sin(th + th0)
            L = np.array(
                [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d], [0, 0, 0, 1]]
            )
            T = T @ L
        return T[:3, :3], T[:3, 3]

    def snakebase(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(R_world_snakebase, p_world_snakebase [m])``: the true snake base."""
        R, p = self.flange(q)
        return R @ self.R_flange_snakebase, p + R @ self.p_flange_snakebase

    def shaft(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(shaft start [m], unit shaft axis)`` of the true tool in the world."""
        R, p = self.flange(q)
        return p + R @ self.p_flange_shaftstart, R @ self.R_flange_snakebase[:, 2]


def line_distance(point_m: FloatArray, start_m: FloatArray, axis: FloatArray) -> float:
    """Distance of ``point_m`` from the line ``start + s · axis`` (unit ``axis``) [m]."""
    w = np.asarray(point_m, dtype=float) - start_m
    return float(np.linalg.norm(w - (w @ axis) * axis))


class World:
    """The truth of one world: the drawn arm, the tool mount, the registration and the specs.

    Args:
        spec: the world's errors.
        cup_center_m: the believed cup center [m], the registration's center of rotation. Shape (3,).
        tool: the nominal tool geometry (the true one is it, mounted per ``spec.tool_mount``).
    """

    def __init__(self, spec: WorldSpec, cup_center_m: FloatArray, tool: ToolGeometry | None = None) -> None:
        self.spec = spec
        self.tool = tool or ToolGeometry()
        seeds = np.random.SeedSequence(spec.seed).spawn(3)
        self.arm = TrueArm(spec.arm, spec.tool_mount, self.tool, np.random.default_rng(seeds[0]))
        self._noise_seed = seeds[1]
        self._sensor_seed = seeds[2]
        self.cup_center_m = np.asarray(cup_center_m, dtype=float)
        self.R_reg = spec.registration.R
        self.o_reg = np.asarray(spec.registration.offset_m)

    # -- registration ---------------------------------------------------------------------------
    def true_point(self, p_m: FloatArray) -> FloatArray:
        """Where an anatomy point the controller believes at ``p_m`` truly is [m]: ``c + R (p − c) + o``."""
        c = self.cup_center_m
        return c + self.R_reg @ (np.asarray(p_m, dtype=float) - c) + self.o_reg

    def true_points(self, p_m: FloatArray) -> FloatArray:
        """``true_point`` of many points. Shape (N, 3)."""
        c = self.cup_center_m
        return (np.asarray(p_m, dtype=float) - c) @ self.R_reg.T + c + self.o_reg

    def anatomy_point(self, p_world_m: FloatArray) -> FloatArray:
        """A true world point in the anatomy's (believed, registered) coordinates [m]: the inverse of ``true_point``."""
        c = self.cup_center_m
        return c + self.R_reg.T @ (np.asarray(p_world_m, dtype=float) - c - self.o_reg)

    def anatomy_points(self, p_world_m: FloatArray) -> FloatArray:
        """``anatomy_point`` of many points. Shape (N, 3)."""
        c = self.cup_center_m
        return (np.asarray(p_world_m, dtype=float) - c - self.o_reg) @ self.R_reg + c

    def true_axis(self, axis: FloatArray) -> FloatArray:
        """A believed anatomy direction, truly. Shape (3,)."""
        return self.R_reg @ np.asarray(axis, dtype=float)

    # -- the true tool --------------------------------------------------------------------------
    def tip(self, q: FloatArray, p_base_tip_m: FloatArray) -> FloatArray:
        """The true tip in the world [m] at joints ``q[:6]`` with the snake tip ``p_base_tip_m`` (its base frame)."""
        R, p = self.arm.snakebase(q)
        return p + R @ p_base_tip_m

    def dock(self, q_guess: FloatArray, hole_m: FloatArray, axis: FloatArray, insertion_m: float) -> FloatArray:
        """Docking as the surgeon guides it (freedrive): joints that put the *true* shaft through the
        true hole ``hole_m`` along the true ``axis`` with ``insertion_m`` of shaft beyond it; θ_6 (the
        roll) stays as in ``q_guess`` (the nominal model's docking there). Gauss-Newton on θ_1..θ_5
        with a finite-difference Jacobian. Shape (7,), the cable at ``q_guess[6]``.

        Raises:
            ValueError: no such pose near ``q_guess`` (residual above 1e-9 m).
        """
        n = np.asarray(axis, dtype=float) / float(np.linalg.norm(axis))
        goal = np.asarray(hole_m, dtype=float) + insertion_m * n

        def residual(th: FloatArray) -> FloatArray:
            R, p = self.arm.snakebase(th)
            return np.concatenate([p - goal, 0.1 * (R[:, 2] - n)])

        th = np.array(q_guess[:6], dtype=float)
        h = 1e-7
        for _ in range(30):
            r = residual(th)
            if float(np.linalg.norm(r)) < 1e-12:
                break
            J = np.empty((6, 5))
            for j in range(5):
                tp = th.copy()
                tp[j] += h
                J[:, j] = (residual(tp) - r) / h
            th[:5] -= np.linalg.lstsq(J, r, rcond=None)[0]
        err = float(np.linalg.norm(residual(th)))
        if err > 1e-9:
            raise ValueError(
                f"the true arm cannot put its shaft through the true hole near the docked pose ({err:.3g} m)"
            )
        return np.append(th, q_guess[6])

    def hole_distance(self, q: FloatArray, hole_m: FloatArray) -> float:
        """Distance of the true shaft axis from the true hole center ``hole_m`` [m]."""
        start, a = self.arm.shaft(q)
        return line_distance(hole_m, start, a)

    def sensor(self) -> TipSensor | None:
        """A new tip sensor of this world (None without one)."""
        if self.spec.sensor.kind == "none":
            return None
        return TipSensor(self.spec.sensor, np.random.default_rng(self._sensor_seed))

    def noise_rng(self) -> np.random.Generator:
        """The encoder noise's generator (a new one from the seed)."""
        return np.random.default_rng(self._noise_seed)


class TipSensor:
    """The world's tip sensor on an explicit clock.

    A sample is taken at the first ``poll`` at or after each instant ``k / rate_hz`` (its stamp is
    that poll's time, its value the truth then plus noise) and delivered at the first ``poll`` at
    or after ``stamp + latency_s``. With ``outlier_rate``, a sample is now and then a gross error;
    from ``stop_s`` on, nothing is taken.
    """

    def __init__(self, spec: SensorSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.frame = SENSOR_FRAME[spec.kind]
        self._rng = rng
        self._next_s: float | None = None
        self._queue: deque[TipSample] = deque()
        self.taken = 0

    def due(self, t_s: float) -> bool:
        """Whether a sample is taken at ``t_s``."""
        if self.spec.stop_s is not None and t_s >= self.spec.stop_s:
            return False
        return self._next_s is None or t_s >= self._next_s - 1e-12

    def take(self, t_s: float, truth_m: FloatArray) -> None:
        """Take the sample due at ``t_s`` of the true tip ``truth_m`` (in ``frame``) [m]."""
        spec = self.spec
        p = np.asarray(truth_m, dtype=float) + self._rng.normal(0.0, spec.noise_m, 3)
        if spec.outlier_rate > 0.0 and self._rng.uniform() < spec.outlier_rate:
            d = self._rng.normal(size=3)
            p = p + d / np.linalg.norm(d) * self._rng.uniform(0.003, 0.010)
        self._queue.append(TipSample(t_s, p, self.frame))
        self.taken += 1
        k = math.floor(t_s * spec.rate_hz + 1e-9) + 1
        self._next_s = k / spec.rate_hz

    def deliver(self, t_s: float) -> list[TipSample]:
        """The samples that have arrived by ``t_s``, oldest first."""
        out = []
        q = self._queue
        while q and q[0].stamp_s + self.spec.latency_s <= t_s + 1e-12:
            out.append(q.popleft())
        return out


class WorldPlant:
    """One run's plant: the true arm's servo, the snake's cable and the sensor, on an explicit clock.

    Args:
        world: the truth.
        q0: the start configuration (docked), 6 joints [rad] + cable [m]. Shape (7,).
        t0_s: the clock at the start [s].
    """

    def __init__(self, world: World, q0: FloatArray, t0_s: float = 0.0) -> None:
        q0 = np.asarray(q0, dtype=float)
        self.world = world
        self.snake = WorldSnake(world.spec.snake, float(q0[6]))
        self.sensor = world.sensor()
        self._tau = world.spec.arm.lag_s
        self._noise = world.spec.arm.joint_noise_rad
        self._rng = world.noise_rng()
        self.q_true = q0[:6].copy()
        self.q_cmd = q0[:6].copy()
        self.cable_m = float(q0[6])
        self.t_s = t0_s

    def place(self, q: FloatArray) -> None:
        """Put the arm and the cable at ``q`` at once (docking); the snake's cable at rest there."""
        q = np.asarray(q, dtype=float)
        self.q_true = q[:6].copy()
        self.q_cmd = q[:6].copy()
        self.cable_m = float(q[6])
        self.snake.cable.reset(self.cable_m)

    def advance(self, t_s: float) -> None:
        """Integrate the joints' lag to ``t_s``: ``q ← q_cmd + (q − q_cmd) e^{−Δt/τ}``."""
        dt = t_s - self.t_s
        if dt <= 0.0:
            return
        if self._tau > 0.0:
            self.q_true = self.q_cmd + (self.q_true - self.q_cmd) * math.exp(-dt / self._tau)
        else:
            self.q_true = self.q_cmd.copy()
        self.t_s = t_s

    def command_arm(self, q6: FloatArray, t_s: float) -> None:
        """The arm's servo target from ``t_s`` on [rad]. Shape (6,)."""
        self.advance(t_s)
        self.q_cmd = np.array(q6[:6], dtype=float)

    def command_cable(self, q_m: float) -> None:
        """The cable motor goes to ``q_m`` [m] (an ideal position servo: at once)."""
        self.cable_m = float(q_m)
        self.snake.move(self.cable_m)

    def measured_q(self, t_s: float) -> FloatArray:
        """The joints as the encoders read them at ``t_s`` (true + white noise) and the cable. Shape (7,)."""
        self.advance(t_s)
        q = self.q_true + (self._rng.normal(0.0, self._noise, 6) if self._noise > 0.0 else 0.0)
        return np.append(q, self.cable_m)

    def true_q(self) -> FloatArray:
        """The true joints and the cable now. Shape (7,)."""
        return np.append(self.q_true, self.cable_m)

    def base_tip(self) -> FloatArray:
        """The true snake tip in its base frame [m]. Shape (3,)."""
        return self.snake.tip()

    def tip(self) -> FloatArray:
        """The true tip in the world [m] now. Shape (3,)."""
        return self.world.tip(self.q_true, self.snake.tip())

    def samples(self, t_s: float) -> list[TipSample]:
        """Poll the sensor at ``t_s``: take a sample if one is due, return those delivered by now."""
        sensor = self.sensor
        if sensor is None:
            return []
        self.advance(t_s)
        if sensor.due(t_s):
            base = self.snake.tip()
            truth = base if sensor.frame == "snakebase" else self.world.anatomy_point(self.world.tip(self.q_true, base))
            sensor.take(t_s, truth)
        return sensor.deliver(t_s)
