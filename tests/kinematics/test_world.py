"""The world's error sources, one test each: every error changes the plant the way its docstring says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workstation.kinematics import ToolGeometry, ur5
from workstation.kinematics.hysteresis import CableHysteresis, HysteresisParams
from workstation.kinematics.snake_physics import PlantParams, SnakePlant
from workstation.kinematics.snake_world import SnakeErrors, WorldSnake, characterization_sweeps, sweep_program
from workstation.kinematics.world import (
    REALISTIC,
    ArmErrors,
    RigidError,
    SensorSpec,
    World,
    WorldPlant,
    WorldSpec,
    random_world,
    rotation_from_rotvec_deg,
)

CUP = np.array([0.45, 0.10, 0.12])
Q0 = np.array([0.37, -1.74, -1.33, -1.89, 1.67, 0.0, 0.0])  # near the seed scenario's docked pose


def _ramp(a: float, b: float, n: int = 200) -> np.ndarray:
    return np.linspace(a, b, n)


# -- the snake ------------------------------------------------------------------------------------
def test_backlash_the_bend_does_not_move_until_the_slack_is_taken_up() -> None:
    b = 0.0002
    op = CableHysteresis(HysteresisParams(backlash_m=b), 0.0)
    op.run(_ramp(0.0, 0.006))  # loading: the bend trails the motor by b/2
    assert op.q_bend_m == pytest.approx(0.006 - b / 2, abs=1e-15)
    at_reversal = op.q_bend_m
    back = op.run(_ramp(0.006, 0.006 - 0.999 * b, 50))  # reversing by just less than the slack
    assert np.all(back == at_reversal)
    op.update(0.006 - b - 1e-5)  # past the slack: it moves
    assert op.q_bend_m == pytest.approx(at_reversal - 1e-5, abs=1e-12)


def test_hysteresis_loop_width_and_smooth_lag_after_a_reversal() -> None:
    h = 0.0003
    op = CableHysteresis(HysteresisParams(hysteresis_m=h, transition_m=h), 0.0)
    up = op.run(_ramp(0.0, 0.008, 2000))
    assert 0.008 - up[-1] == pytest.approx(h / 2, rel=1e-6)  # loading: the bend lags by h/2 (saturated)
    down = op.run(_ramp(0.008, 0.001, 2000))
    assert down[-1] - 0.001 == pytest.approx(h / 2, rel=1e-6)  # unloading: it leads by h/2
    # The loop's width at the same motor position is h.
    q_mid = 0.004
    bend_up = np.interp(q_mid, _ramp(0.0, 0.008, 2000), up)
    bend_dn = np.interp(q_mid, _ramp(0.001, 0.008, 2000), down[::-1])
    assert bend_dn - bend_up == pytest.approx(h, rel=1e-4)
    # Right after the reversal the bend stands still and then follows smoothly: dq_bend/dq = 1 − e^{−Δ/h}.
    op2 = CableHysteresis(HysteresisParams(hysteresis_m=h, transition_m=h), 0.0)
    op2.run(_ramp(0.0, 0.008, 2000))
    start = op2.q_bend_m
    travel = np.linspace(0.0, 3 * h, 61)[1:]
    bend = np.array([start - op2.update(0.008 - d) for d in travel])  # how far the bend came back
    expected = travel - h * (1.0 - np.exp(-travel / h))
    assert np.allclose(bend, expected, atol=1e-9)
    assert bend[0] < 0.05 * travel[0]  # almost no motion at first


def test_stiffness_scale_a_stiffer_tube_bends_less_for_the_same_cable() -> None:
    nominal = SnakePlant()
    for scale in (0.92, 1.08):
        snake = WorldSnake(SnakeErrors(stiffness_scale=scale), 0.0)
        assert snake.plant.params.joint_stiffness_mean_nm_per_rad == pytest.approx(0.42 * scale)
        snake.move(0.008)
        bend, bend0 = snake.plant.total_bend(0.008), nominal.total_bend(0.008)
        assert (bend < bend0) if scale > 1 else (bend > bend0)
        assert float(np.linalg.norm(snake.tip() - nominal.tip(0.008))) > 0.2e-3  # it matters: tenths of a mm


def test_world_snake_without_errors_is_the_plant() -> None:
    snake = WorldSnake(SnakeErrors(), 0.0)
    plant = SnakePlant()
    for q in (0.0, 0.003, 0.009, 0.004):
        snake.move(q)
        assert np.array_equal(snake.tip(), plant.tip(q))


def test_characterization_sweeps_loading_and_unloading_with_noise() -> None:
    errors = SnakeErrors(hysteresis_m=0.0003, backlash_m=0.00015)
    q, direction, tips = characterization_sweeps(errors, noise_m=1e-4, seed=1)
    assert np.array_equal(q, sweep_program())
    assert q.min() == 0.0 and q.max() == pytest.approx(PlantParams().q_max_m)
    assert set(direction.tolist()) == {-1.0, 1.0}
    _, _, clean = characterization_sweeps(errors, noise_m=0.0, seed=1)
    noise = tips - clean
    assert 0.9e-4 < noise.std() < 1.1e-4
    # The same motor position loading and unloading: different tips (the hysteresis is in the data).
    i_up = int(np.argmin(np.abs(q[:200] - 0.0045)))
    i_dn = 200 + int(np.argmin(np.abs(q[200:450] - 0.0045)))
    assert direction[i_up] == 1 and direction[i_dn] == -1
    assert float(np.linalg.norm(clean[i_up] - clean[i_dn])) > 0.5e-3


# -- the arm --------------------------------------------------------------------------------------
def test_arm_lag_first_order_toward_the_command() -> None:
    spec = WorldSpec(arm=ArmErrors(lag_s=0.01))
    plant = WorldPlant(World(spec, CUP), Q0)
    step = np.zeros(6)
    step[0] = 0.01
    plant.command_arm(Q0[:6] + step, 0.0)
    for t in (0.005, 0.01, 0.03):
        plant.advance(t)
        assert plant.q_true[0] - Q0[0] == pytest.approx(0.01 * (1.0 - math.exp(-t / 0.01)), rel=1e-12)
    ideal = WorldPlant(World(WorldSpec(), CUP), Q0)
    ideal.command_arm(Q0[:6] + step, 0.0)
    ideal.advance(0.001)
    assert ideal.q_true[0] == Q0[0] + 0.01  # no lag: there at once


def test_joint_noise_white_with_the_given_sigma() -> None:
    sigma = 1e-5
    plant = WorldPlant(World(WorldSpec(arm=ArmErrors(joint_noise_rad=sigma)), CUP), Q0)
    reads = np.array([plant.measured_q(k * 0.008) for k in range(4000)])
    err = reads[:, :6] - Q0[:6]
    assert np.allclose(err.std(axis=0), sigma, rtol=0.06)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma / math.sqrt(4000))
    lag1 = np.mean(err[1:] * err[:-1]) / np.mean(err * err)
    assert abs(lag1) < 0.05  # white
    assert np.all(reads[:, 6] == Q0[6])  # the cable's encoder is exact


def test_dh_errors_drawn_with_the_given_sigma_and_move_the_flange() -> None:
    ideal = World(WorldSpec(), CUP).arm
    R0, p0 = ideal.flange(Q0)
    T = ur5.fk_flange(Q0[:6])
    assert np.allclose(R0, T[:3, :3], atol=1e-12) and np.allclose(p0, T[:3, 3], atol=1e-12)
    lengths, angles, moves = [], [], []
    for seed in range(40):
        arm = World(WorldSpec(seed=seed, arm=ArmErrors(dh_error_m=2e-4, dh_error_rad=3e-4)), CUP).arm
        lengths += [*(arm.d_m - ur5.D_M), *(arm.a_m - ur5.A_M)]
        angles += [*(arm.alpha_rad - ur5.ALPHA_RAD), *arm.theta0_rad]
        moves.append(float(np.linalg.norm(arm.flange(Q0)[1] - p0)))
    assert np.std(lengths) == pytest.approx(2e-4, rel=0.1)
    assert np.std(angles) == pytest.approx(3e-4, rel=0.1)
    assert 2e-4 < np.median(moves) < 5e-3  # the true flange is off by tenths of a mm to mm
    same = World(WorldSpec(seed=7, arm=ArmErrors(dh_error_m=2e-4)), CUP).arm
    again = World(WorldSpec(seed=7, arm=ArmErrors(dh_error_m=2e-4)), CUP).arm
    assert np.array_equal(same.d_m, again.d_m)  # reproducible from the seed


def test_tool_mount_moves_the_tool_rigidly_on_the_flange() -> None:
    tool = ToolGeometry()
    offset = (0.0003, -0.0002, 0.0004)
    w = World(WorldSpec(tool_mount=RigidError(offset_m=offset)), CUP)
    R, p = w.arm.flange(Q0)
    Rb, pb = w.arm.snakebase(Q0)
    assert np.allclose(pb, p + R @ (np.array(offset) + [0, 0, tool.flange_to_snakebase_m]), atol=1e-15)
    rot = (0.15, -0.1, 0.2)
    w = World(WorldSpec(tool_mount=RigidError(rotation_deg=rot)), CUP)
    Rb, pb = w.arm.snakebase(Q0)
    start, axis = w.arm.shaft(Q0)
    tilt = math.degrees(math.acos(float(np.clip(axis @ R[:, 2], -1, 1))))
    assert tilt == pytest.approx(math.hypot(0.15, 0.1), rel=1e-6)  # the rotation about x and y tilts the shaft
    assert np.allclose(Rb, R @ rotation_from_rotvec_deg(rot), atol=1e-15)
    tip_shift = float(np.linalg.norm(pb - (p + R[:, 2] * tool.flange_to_snakebase_m)))
    assert tip_shift == pytest.approx(math.radians(tilt) * tool.flange_to_snakebase_m, rel=1e-3)


def test_registration_rotates_about_the_cup_center_then_offsets() -> None:
    o, rot = (-0.0004, 0.0003, 0.0002), (0.2, 0.3, -0.1)
    w = World(WorldSpec(registration=RigidError(o, rot)), CUP)
    assert np.allclose(w.true_point(CUP), CUP + o, atol=1e-15)
    p = CUP + np.array([0.0, 0.0, -0.06])
    R = rotation_from_rotvec_deg(rot)
    assert np.allclose(w.true_point(p), CUP + R @ (p - CUP) + o, atol=1e-15)
    assert np.allclose(w.anatomy_point(w.true_point(p)), p, atol=1e-15)
    pts = np.array([p, CUP, CUP + 0.01])
    assert np.allclose(w.true_points(pts), [w.true_point(x) for x in pts], atol=1e-15)
    d0 = np.linalg.norm(pts[0] - pts[2])
    assert float(np.linalg.norm(w.true_point(pts[0]) - w.true_point(pts[2]))) == pytest.approx(d0, rel=1e-12)


# -- the tip sensor -------------------------------------------------------------------------------
def _poll(spec: SensorSpec, seconds: float = 2.0, dt: float = 0.008):
    plant = WorldPlant(World(WorldSpec(sensor=spec), CUP), Q0)
    got = []
    for k in range(int(seconds / dt)):
        t = k * dt
        got += [(t, s) for s in plant.samples(t)]
    return plant, got


def test_sensor_rate_latency_noise_and_frame() -> None:
    spec = SensorSpec("fbg", noise_m=1e-4, rate_hz=40.0, latency_s=0.02)
    plant, got = _poll(spec)
    assert len(got) == pytest.approx(2.0 * 40.0, abs=2)
    for t, s in got:
        assert s.frame == "snakebase"
        assert spec.latency_s <= t - s.stamp_s < spec.latency_s + 0.008 + 1e-12  # delivered at the first poll after
    truth = plant.base_tip()
    err = np.array([s.p_m - truth for _, s in got])
    assert 0.8e-4 < err.std() < 1.2e-4
    em_plant, em = _poll(SensorSpec("em", noise_m=0.0, rate_hz=100.0))
    true_anatomy = em_plant.world.anatomy_point(em_plant.tip())
    assert all(s.frame == "anatomy" and np.allclose(s.p_m, true_anatomy, atol=1e-15) for _, s in em)


def test_sensor_outliers_and_stop() -> None:
    _, got = _poll(SensorSpec("fbg", noise_m=0.0, rate_hz=100.0, outlier_rate=0.2))
    base = WorldPlant(World(WorldSpec(), CUP), Q0).base_tip()
    big = [float(np.linalg.norm(s.p_m - base)) for _, s in got]
    n_out = sum(d > 2.9e-3 for d in big)
    assert 0.1 * len(got) < n_out < 0.3 * len(got)
    assert all(d < 1e-15 or 2.9e-3 < d < 10.1e-3 for d in big)
    _, stopped = _poll(SensorSpec("fbg", rate_hz=100.0, stop_s=0.5))
    assert stopped and max(s.stamp_s for _, s in stopped) < 0.5


# -- docking and the wall -------------------------------------------------------------------------
def test_docking_by_hand_puts_the_true_shaft_in_the_true_hole_and_the_wall_distance() -> None:
    w = World(REALISTIC, CUP)
    hole_believed = np.array([0.44353, 0.1, 0.095852])
    axis_believed = np.array([-0.258819, 0.0, -0.965926])
    hole, axis = w.true_point(hole_believed), w.true_axis(axis_believed)
    assert float(np.linalg.norm(hole - hole_believed)) > 1e-4  # the registration moved it
    q = w.dock(Q0, hole, axis, 0.04)
    assert w.hole_distance(q, hole) < 1e-9
    R, pb = w.arm.snakebase(q)
    assert np.allclose(pb, hole + 0.04 * axis, atol=1e-9) and np.allclose(R[:, 2], axis, atol=1e-8)
    # The wall distance: a hole center 1.2 mm off the shaft's axis (sideways) is 1.2 mm away, whatever the depth.
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    for depth in (-0.02, 0.0, 0.03):
        assert w.hole_distance(q, hole + 1.2e-3 * side + depth * axis) == pytest.approx(1.2e-3, rel=1e-6)
    with pytest.raises(ValueError, match="cannot put its shaft"):
        w.dock(Q0, hole + [0.5, 0.0, 0.0], axis, 0.04)


def test_random_worlds_have_the_realistic_spread() -> None:
    worlds = [random_world(s) for s in range(30)]
    h = [w.snake.hysteresis_m for w in worlds]
    assert min(h) >= 0.0002 and max(h) <= 0.0004 and np.std(h) > 3e-5
    k = [w.snake.stiffness_scale for w in worlds]
    assert min(k) >= 0.92 and max(k) <= 1.08
    assert len({w.registration.offset_m for w in worlds}) == 30
    assert random_world(5) == random_world(5)
    norms = [float(np.linalg.norm(w.tool_mount.offset_m)) for w in worlds]
    ref = float(np.linalg.norm(REALISTIC.tool_mount.offset_m))
    assert 0.5 * ref <= min(norms) and max(norms) <= 1.5 * ref
