"""The physical snake plant: geometry, statics and input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workstation.kinematics.snake_physics import PlantParams, SnakePlant

Q_MAX = 0.009


@pytest.fixture(scope="module")
def plant() -> SnakePlant:
    return SnakePlant()


def test_straight_at_zero(plant: SnakePlant) -> None:
    np.testing.assert_allclose(plant.tip(0.0), [0.0, 0.0, 0.035], atol=1e-15)
    assert np.all(plant.joint_angles(0.0) == 0.0)
    assert plant.cable_tension(0.0) == 0.0


def test_tip_x_monotone_and_in_plane(plant: SnakePlant) -> None:
    tips = np.array([plant.tip(q) for q in np.linspace(0.0, Q_MAX, 901)])
    assert np.all(np.diff(tips[:, 0]) > 0.0)
    assert np.all(tips[:, 1] == 0.0)
    assert np.all(np.diff(tips[:, 2]) < 0.0)


def test_total_bend_and_tension_in_range(plant: SnakePlant) -> None:
    bend = math.degrees(plant.total_bend(Q_MAX))
    assert 90.0 <= bend <= 110.0
    assert 1.0 < plant.cable_tension(Q_MAX) < 20.0
    bends = [plant.total_bend(q) for q in np.linspace(0.0, Q_MAX, 50)]
    assert np.all(np.diff(bends) > 0.0)


def test_not_constant_curvature(plant: SnakePlant) -> None:
    theta = plant.joint_angles(Q_MAX)
    assert theta.shape == (27,)
    assert np.all(theta > 0.0)
    assert np.all(np.diff(theta) < 0.0)  # distal joints bend less
    assert theta[-1] < 0.75 * theta[0]


def test_statics_equations_hold(plant: SnakePlant) -> None:
    p = plant.params
    q = 0.0063
    theta = plant.joint_angles(q)
    t0 = plant.cable_tension(q)
    phi = np.concatenate([[0.0], np.cumsum(theta)[:-1]])
    tension = t0 * np.exp(-p.friction_coeff_per_rad * phi)
    np.testing.assert_allclose(plant.joint_stiffness_nm_per_rad * theta, p.cable_offset_m * tension, rtol=1e-12)
    take_up = p.cable_offset_m * theta.sum() + t0 / p.cable_stiffness_n_per_m
    assert take_up == pytest.approx(q, abs=1e-12)


def test_backbone_consistent_with_tip(plant: SnakePlant) -> None:
    for q in (0.0, 0.002, 0.0055, Q_MAX):
        frames = plant.backbone(q)
        assert frames.shape == (29, 4, 4)
        np.testing.assert_array_equal(frames[0], np.eye(4))
        np.testing.assert_allclose(frames[-1, :3, 3], plant.tip(q), atol=1e-15)
        # Rotations are proper, about +y; the tip frame's z axis is at the total bend.
        for T in frames:
            np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(T[3], [0, 0, 0, 1])
        bend = plant.total_bend(q)
        np.testing.assert_allclose(frames[-1, :3, 2], [math.sin(bend), 0, math.cos(bend)])
        # Each link leaves its proximal frame along that frame's z axis.
        d = np.diff(frames[:, :3, 3], axis=0)
        z_axes = frames[:-1, :3, 2]
        np.testing.assert_allclose(np.cross(d, z_axes), 0.0, atol=1e-15)


def test_segment_lengths_preserved(plant: SnakePlant) -> None:
    h = 0.035 / 27
    expected = np.array([h / 2] + [h] * 26 + [h / 2])
    for q in (0.0, 0.004, Q_MAX):
        seg = np.linalg.norm(np.diff(plant.backbone(q)[:, :3, 3], axis=0), axis=1)
        np.testing.assert_allclose(seg, expected, rtol=1e-12)
        assert seg.sum() == pytest.approx(0.035, rel=1e-12)


def test_warm_start_does_not_change_results() -> None:
    cold = SnakePlant()
    warm = SnakePlant()
    rng = np.random.default_rng(3)
    for q in rng.uniform(0.0, Q_MAX, 40):
        warm.tip(float(rng.uniform(0.0, Q_MAX)))  # arbitrary previous solution
        np.testing.assert_allclose(warm.tip(q), SnakePlant().tip(q), atol=1e-13)
    assert cold.tip(Q_MAX)[0] == pytest.approx(warm.tip(Q_MAX)[0], abs=1e-13)


@pytest.mark.parametrize("bad", [-1e-4, 0.0095, math.nan, math.inf, -math.inf, "abc"])
def test_bad_q_raises(plant: SnakePlant, bad: object) -> None:
    with pytest.raises(ValueError, match="q_sdm_m") as info:
        plant.tip(bad)  # type: ignore[arg-type]
    assert repr(bad) in str(info.value) or str(bad) in str(info.value)
    with pytest.raises(ValueError, match="q_sdm_m"):
        plant.joint_angles(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q_sdm_m"):
        plant.backbone(bad)  # type: ignore[arg-type]


def test_tiny_excursion_is_clamped(plant: SnakePlant) -> None:
    np.testing.assert_allclose(plant.tip(-1e-12), plant.tip(0.0))
    np.testing.assert_allclose(plant.tip(Q_MAX + 1e-12), plant.tip(Q_MAX))


def test_params_validated() -> None:
    with pytest.raises(ValueError, match="cable_offset_m"):
        PlantParams(cable_offset_m=0.0)
    with pytest.raises(ValueError, match="friction"):
        PlantParams(friction_coeff_per_rad=-0.1)


def test_frictionless_uniform_tube_is_constant_curvature() -> None:
    plant = SnakePlant(PlantParams(friction_coeff_per_rad=0.0, stiffness_gradient=0.0))
    theta = plant.joint_angles(Q_MAX)
    np.testing.assert_allclose(theta, theta[0], rtol=1e-12)


def test_tips_of_many_cable_values_equal_tip_of_each(plant: SnakePlant) -> None:
    edges = [0.0, 1e-12, 4.5e-3, 9e-3, 9e-3 + 5e-10, -5e-10]
    q = np.concatenate([edges, np.random.default_rng(3).uniform(0, 9e-3, 300)])
    many = plant.tips(q)
    assert many.shape == (len(q), 3)
    # tip warm-starts from its last solve, tips from the frictionless bound: both stop at the same
    # 1e-13 m residual, a few 1e-13 m apart on the tip.
    one = np.array([plant.tip(float(v)) for v in q])
    np.testing.assert_allclose(many, one, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(many[0], plant.tip(0.0))  # straight: the links summed, as tip does


@pytest.mark.parametrize("bad", [np.array([np.nan]), np.array([0.0, np.inf]), np.array([0.01]), np.zeros((2, 2))])
def test_tips_rejects_bad_input(plant: SnakePlant, bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="q_sdm_m"):
        plant.tips(bad)
