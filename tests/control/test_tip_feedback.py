"""The tip correction: the sensor estimate (latency, outliers, re-acquisition, fallback) and the
direction-dependent model's part."""

from __future__ import annotations

import numpy as np
import pytest

from workstation.control import FeedbackError, FeedbackSettings, TipCorrection
from workstation.core import TipSample
from workstation.kinematics import DirectionalSnakeModel, HysteresisParams, RobotModel, load_default, ur5

DT = 0.008
Q0 = np.array([0.37, -1.74, -1.33, -1.89, 1.67, 0.0, 0.004])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel(load_default())


def _model_tip(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    return robot.tip_position(q)


def _base_tip(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    return robot.snake.tip_vector(float(q[6]))


def _drive(
    corr: TipCorrection,
    robot: RobotModel,
    truth_offset,
    seconds: float,
    t0: float = 0.0,
    rate_hz: float = 40.0,
    latency_s: float = 0.0,
    motion=None,
    noise: float = 0.0,
    frame: str = "anatomy",
    seed: int = 0,
    outlier_at: set[int] | None = None,
) -> tuple[float, list[np.ndarray]]:
    """Run periods: the true tip is the model tip + ``truth_offset(t)`` (anatomy) or base tip + it
    (snakebase); samples at ``rate_hz``, delivered ``latency_s`` late. Returns (t end, offsets)."""
    rng = np.random.default_rng(seed)
    pending: list[TipSample] = []
    next_s = t0
    out = []
    n = 0
    k = 0
    t = t0
    while t < t0 + seconds - 1e-12:
        t = t0 + k * DT
        q = Q0 if motion is None else motion(t)
        if t >= next_s - 1e-12:
            truth = (_model_tip(robot, q) if frame == "anatomy" else _base_tip(robot, q)) + truth_offset(t)
            p = truth + rng.normal(0.0, noise, 3)
            if outlier_at and n in outlier_at:
                p = p + np.array([0.003, 0.0, 0.0])  # beyond the gate (2 mm), within offset_max_m (5 mm)
            pending.append(TipSample(t, p, frame))
            n += 1
            next_s += 1.0 / rate_hz
        ready = [s for s in pending if s.stamp_s + latency_s <= t + 1e-12]
        pending = [s for s in pending if s.stamp_s + latency_s > t + 1e-12]
        out.append(corr.update(t, q, ready).copy())
        k += 1
    return t, out


def test_constant_offset_is_estimated_in_the_anatomy_frame(robot: RobotModel) -> None:
    off = np.array([0.0012, -0.0008, 0.0005])
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    _, offs = _drive(corr, robot, lambda t: off, 2.0)
    assert np.allclose(offs[-1], off, atol=1e-7)
    assert corr.state == "sensor" and "offset" in corr.message
    assert corr.counts.accepted == corr.counts.received and corr.counts.rejected == 0


def test_snakebase_offset_is_applied_in_the_world_through_the_model_rotation(robot: RobotModel) -> None:
    off_base = np.array([0.0006, 0.0, -0.0003])
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="snakebase")
    _, offs = _drive(corr, robot, lambda t: off_base, 1.0, rate_hz=100.0, frame="snakebase")
    R = robot.state(Q0).arm.R
    assert np.allclose(offs[-1], R @ off_base, atol=1e-8)


def test_latency_is_compensated_by_comparing_with_the_model_tip_when_the_sample_was_taken(
    robot: RobotModel,
) -> None:
    """The tip moves (the cable sweeps); samples arrive 60 ms late. The estimate is the model's error,
    not the error plus how far the tip moved meanwhile."""
    off = np.array([0.0005, 0.0002, -0.0004])

    def motion(t: float) -> np.ndarray:
        q = Q0.copy()
        q[6] = 0.002 + 0.002 * t  # 2 mm/s of cable: the tip moves ~7 mm/s
        return q

    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    _, offs = _drive(corr, robot, lambda t: off, 1.5, latency_s=0.06, motion=motion)
    assert float(np.linalg.norm(offs[-1] - off)) < 2e-5  # 20 µm; the tip moved ~0.4 mm in 60 ms


def test_noise_is_filtered(robot: RobotModel) -> None:
    off = np.array([0.001, 0.0, 0.0])
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    _, offs = _drive(corr, robot, lambda t: off, 6.0, noise=0.25e-3)
    err = np.array(offs[250:]) - off  # after 2 s
    assert np.sqrt(np.mean(err**2)) < 0.1e-3  # per axis, from 0.25 mm per sample


def test_an_outlier_is_rejected(robot: RobotModel) -> None:
    off = np.array([0.0005, 0.0, 0.0])
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    _, offs = _drive(corr, robot, lambda t: off, 2.0, outlier_at={30})
    assert corr.counts.rejected == 1
    assert float(np.max(np.abs(np.array(offs) - off)[100:])) < 1e-9  # the 3 mm jump never reached the offset


def test_a_lasting_change_beyond_the_gate_is_reacquired(robot: RobotModel) -> None:
    def off(t: float) -> np.ndarray:
        return np.array([0.0005, 0.0, 0.0]) if t < 1.0 else np.array([0.0035, 0.0, 0.0])

    s = FeedbackSettings()
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy", settings=s)
    _, offs = _drive(corr, robot, off, 2.5)
    assert corr.counts.reacquired == 1 and corr.counts.rejected == s.reacquire_after
    assert np.allclose(offs[-1], off(2.0), atol=1e-7)
    steps = np.linalg.norm(np.diff(np.array(offs), axis=0), axis=1)
    assert steps.max() <= s.offset_speed_max_m_s * DT + 1e-12  # the new offset is taken up at a bounded speed


def test_when_samples_stop_it_says_so_and_returns_to_the_model_without_a_jump(robot: RobotModel) -> None:
    off = np.array([0.0012, 0.0, 0.0])
    s = FeedbackSettings()
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy", settings=s)
    t, offs = _drive(corr, robot, lambda t: off, 1.0)
    assert corr.state == "sensor"
    history = []
    for k in range(1, 200):  # no more samples
        history.append(corr.update(t + k * DT, Q0, []).copy())
        if k * DT < s.timeout_s - DT:
            assert corr.state == "sensor"
    assert corr.state == "stale" and "no sample" in corr.message and "model only" in corr.message
    assert np.allclose(history[-1], 0.0)
    steps = np.linalg.norm(np.diff(np.array([offs[-1], *history]), axis=0), axis=1)
    assert steps.max() <= s.fallback_speed_m_s * DT + 1e-12
    assert corr.counts.stale_periods > 0


def test_an_implausible_offset_is_not_believed(robot: RobotModel) -> None:
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    _, offs = _drive(corr, robot, lambda t: np.array([0.009, 0.0, 0.0]), 1.0)  # beyond offset_max_m (5 mm)
    assert np.allclose(offs[-1], 0.0) and corr.counts.accepted == 0 and corr.counts.rejected > 0


def test_a_sample_in_another_frame_is_an_error(robot: RobotModel) -> None:
    corr = TipCorrection(robot, Q0, 0.0, sensor_frame="anatomy")
    with pytest.raises(FeedbackError, match="snakebase"):
        corr.update(0.01, Q0, [TipSample(0.0, np.zeros(3), "snakebase")])
    with pytest.raises(FeedbackError, match="frame"):
        TipCorrection(robot, Q0, 0.0, sensor_frame="flange")


def test_settings_are_checked() -> None:
    with pytest.raises(FeedbackError, match="gate_m"):
        FeedbackSettings(gate_m=0.0)
    with pytest.raises(FeedbackError, match="time_constant_s"):
        FeedbackSettings(time_constant_s=(0.1,))  # type: ignore[arg-type]


def test_directional_model_corrects_by_the_curve_at_the_bend(robot: RobotModel) -> None:
    h = HysteresisParams(backlash_m=0.0002, hysteresis_m=0.0003, transition_m=0.0003)
    model = DirectionalSnakeModel(robot.snake, h)
    q = Q0.copy()
    q[6] = 0.0
    corr = TipCorrection(robot, q, 0.0, directional=model)
    assert corr.state == "model" and np.allclose(corr.offset_m, 0.0)
    from workstation.kinematics import CableHysteresis

    op = CableHysteresis(h, 0.0)
    R = np.array(ur5.fk_scalar(q)[2]).reshape(3, 3)
    for c in np.concatenate([np.linspace(0.0, 0.007, 100), np.linspace(0.007, 0.005, 50)]):
        q[6] = c
        off = corr.update(0.0, q, [])
        bend = op.update(c)
        expected = R @ (robot.snake.tip_vector(bend) - robot.snake.tip_vector(c))
        assert np.allclose(off, expected, atol=1e-15)
    assert float(np.linalg.norm(off)) > 0.3e-3  # unloading: the tip leads the one-curve model
    plain = TipCorrection(robot, Q0, 0.0)
    assert plain.state == "none" and np.allclose(plain.update(0.1, Q0, []), 0.0)
