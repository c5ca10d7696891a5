"""UR5 DH kinematics: fast path vs reference, Jacobians vs finite differences, DH vs URDF.

Frames: ``world`` = DH frame 0 (UR base), ``flange`` = DH frame 6; URDF frames as named in
``workstation.kinematics.urdf_model``. Metres and radians throughout.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from workstation.kinematics import ur5, urdf_model
from workstation.kinematics.ur5 import (
    JOINT_NAMES,
    Q_MAX_RAD,
    Q_MIN_RAD,
    QD_MAX_RAD_S,
    axes_and_flange,
    fk_all,
    fk_flange,
)

TWO_PI = 2 * math.pi

q_strategy = arrays(
    np.float64,
    (6,),
    elements=st.floats(-TWO_PI, TWO_PI, allow_nan=False, allow_infinity=False),
)
#: A point fixed to link 6, in flange coordinates [m] (a tool up to 30 cm away).
p6_strategy = arrays(
    np.float64,
    (3,),
    elements=st.floats(-0.3, 0.3, allow_nan=False, allow_infinity=False),
)


def _vee(S: np.ndarray) -> np.ndarray:
    """Vector of the antisymmetric part of a 3×3 matrix (inverse of ``skew``)."""
    A = 0.5 * (S - S.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


@pytest.fixture(scope="module")
def urdf():  # yourdfpy.URDF, kinematics only (no meshes: fast)
    return urdf_model.load_ur5_urdf(load_meshes=False)


def _random_qs(n: int, seed: int) -> np.ndarray:
    """``n`` random configurations within the joint limits, plus a few special ones."""
    rng = np.random.default_rng(seed)
    special = np.array(
        [
            np.zeros(6),
            np.full(6, math.pi / 2),
            np.full(6, -math.pi / 2),
            [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0],  # UR "upright" home
            [math.pi, -math.pi, math.pi, -TWO_PI, TWO_PI, math.pi],
        ]
    )
    return np.vstack([special, rng.uniform(Q_MIN_RAD, Q_MAX_RAD, size=(n, 6))])


# --------------------------------------------------------------------------- DH model itself


@settings(max_examples=200, deadline=None)
@given(q=q_strategy)
def test_fast_path_matches_fk_all(q: np.ndarray) -> None:
    Ts = fk_all(q)
    ak = axes_and_flange(q)
    for i in range(6):
        np.testing.assert_allclose(ak.z[i], Ts[i][:3, 2], atol=1e-12)
        np.testing.assert_allclose(ak.o[i], Ts[i][:3, 3], atol=1e-12)
    np.testing.assert_allclose(ak.R, Ts[6][:3, :3], atol=1e-12)
    np.testing.assert_allclose(ak.p, Ts[6][:3, 3], atol=1e-12)
    np.testing.assert_array_equal(fk_flange(q), Ts[6])


@settings(max_examples=200, deadline=None)
@given(q=q_strategy)
def test_rotations_orthonormal(q: np.ndarray) -> None:
    Ts = fk_all(q)
    np.testing.assert_array_equal(Ts[0], np.eye(4))
    for R in [*Ts[:, :3, :3], axes_and_flange(q).R]:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(R) - 1.0) < 1e-12
    np.testing.assert_array_equal(Ts[:, 3, :], np.tile([0.0, 0.0, 0.0, 1.0], (7, 1)))


@settings(max_examples=100, deadline=None)
@given(q=q_strategy, p6=p6_strategy)
def test_jacobians_match_finite_differences(q: np.ndarray, p6: np.ndarray) -> None:
    """``point_jacobian`` / ``geometric_jacobian`` vs central differences of ``fk_flange``.

    Linear part: d(T_world_flange(q) · p6)/dq_i. Angular part: skew(ω_i) ≈ (dR/dq_i) Rᵀ.
    """
    h = 1e-6
    T = fk_flange(q)
    p_world = T[:3, :3] @ p6 + T[:3, 3]
    ak = axes_and_flange(q)
    Jv = ak.point_jacobian(p_world)
    J = ak.geometric_jacobian(p_world)
    assert Jv.shape == (3, 6)
    assert J.shape == (6, 6)
    np.testing.assert_array_equal(J[:3], Jv)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        Tp, Tm = fk_flange(q + dq), fk_flange(q - dq)
        v_fd = ((Tp[:3, :3] @ p6 + Tp[:3, 3]) - (Tm[:3, :3] @ p6 + Tm[:3, 3])) / (2 * h)
        np.testing.assert_allclose(Jv[:, i], v_fd, atol=1e-8)
        dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h)
        W = dR @ T[:3, :3].T
        np.testing.assert_allclose(W, -W.T, atol=1e-8)  # really a skew matrix
        np.testing.assert_allclose(J[3:, i], _vee(W), atol=1e-8)


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros(7), np.zeros((6, 1)), np.zeros((2, 6)), np.float64(0.0)])
def test_fk_all_rejects_bad_shape(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="shape"):
        fk_all(bad)


def test_fk_all_accepts_lists() -> None:
    np.testing.assert_array_equal(fk_all([0.0] * 6), fk_all(np.zeros(6)))


def test_flange_poses_match_fk_flange() -> None:
    qs = _random_qs(300, 11)
    R, p = ur5.flange_poses(qs)
    for i, q in enumerate(qs):
        T = fk_flange(q)
        np.testing.assert_allclose(R[i], T[:3, :3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(p[i], T[:3, 3], rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- closed-form IK


def _wrapped(d: np.ndarray) -> np.ndarray:
    return np.array([math.remainder(float(x), TWO_PI) for x in d])


@settings(max_examples=300, deadline=None)
@given(q=arrays(np.float64, (6,), elements=st.floats(-math.pi, math.pi, allow_nan=False)))
def test_inverse_finds_the_configuration_and_only_true_solutions(q: np.ndarray) -> None:
    # Away from the wrist and elbow singularities, where the branches are isolated.
    if abs(math.sin(q[4])) < 0.05 or abs(math.sin(q[2])) < 0.05:
        return
    T = fk_flange(q)
    sols = ur5.inverse(T)
    assert 1 <= len(sols) <= 8
    for s in sols:
        assert np.all(np.abs(s.q) <= math.pi)
        np.testing.assert_allclose(fk_flange(s.q), T, rtol=0, atol=1e-9)
    assert min(np.abs(_wrapped(s.q - q)).max() for s in sols) < 1e-7
    # The branches differ: each sign triple once.
    assert len({(s.shoulder, s.wrist, s.elbow) for s in sols}) == len(sols)


def test_inverse_of_a_typical_pose_has_eight_branches() -> None:
    q = np.array([0.37, -1.74, -1.33, -1.89, 1.67, 0.3])
    sols = ur5.inverse(fk_flange(q))
    assert len(sols) == 8
    assert {(s.shoulder, s.wrist, s.elbow) for s in sols} == {
        (a, b, c) for a in (1, -1) for b in (1, -1) for c in (1, -1)
    }


def test_inverse_out_of_reach_is_empty() -> None:
    T = np.eye(4)
    T[:3, 3] = (1.5, 0.0, 0.1)  # beyond the 0.85 m reach
    assert ur5.inverse(T) == []
    T[:3, 3] = (0.0, 0.05, 0.3)  # inside the shoulder's d4 cylinder: no θ1
    assert ur5.inverse(T) == []


# --------------------------------------------------------------------------- URDF vs DH


def test_urdf_path_found() -> None:
    path = urdf_model.ur5_urdf_path()
    assert path.is_file()
    assert path.name == "ur5_robot.urdf"
    assert path.parent.parent.name == "ur_description"


def test_urdf_path_missing_raises(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(urdf_model, "_candidate_roots", lambda: [tmp_path])
    with pytest.raises(FileNotFoundError, match="example-robot-data"):
        urdf_model.ur5_urdf_path()


def test_urdf_joint_order(urdf) -> None:
    assert tuple(urdf.actuated_joint_names) == JOINT_NAMES == urdf_model.URDF_JOINT_NAMES
    assert urdf.base_link == urdf_model.URDF_ROOT_LINK


def test_fixed_transforms_match_urdf_file(urdf) -> None:
    """The constants are the URDF's own fixed joints (the file rounds π to 12 digits)."""
    root = urdf_model.URDF_ROOT_LINK
    T_root_base = urdf.get_transform(urdf_model.URDF_DH_BASE_LINK, root)
    T_root_baselink = urdf.get_transform("base_link", root)
    T_wrist3_tool0 = urdf.get_transform(urdf_model.URDF_FLANGE_LINK, urdf_model.URDF_WRIST3_LINK)
    np.testing.assert_allclose(T_root_base @ urdf_model.T_BASE_WORLD, urdf_model.T_URDFROOT_WORLD, atol=1e-10)
    np.testing.assert_allclose(T_root_baselink @ urdf_model.T_BASELINK_WORLD, urdf_model.T_URDFROOT_WORLD, atol=1e-10)
    np.testing.assert_allclose(T_wrist3_tool0 @ urdf_model.T_TOOL0_FLANGE, urdf_model.T_WRIST3_FLANGE, atol=1e-10)
    np.testing.assert_allclose(urdf_model.T_world_urdfroot() @ urdf_model.T_URDFROOT_WORLD, np.eye(4), atol=1e-15)


def test_dh_to_urdf_cfg_is_identity() -> None:
    q = np.linspace(-3.0, 3.0, 6)
    cfg = urdf_model.dh_to_urdf_cfg(q)
    np.testing.assert_array_equal(cfg, q)
    assert cfg is not q
    np.testing.assert_array_equal(urdf_model.urdf_to_dh_cfg(cfg), q)
    with pytest.raises(ValueError, match="shape"):
        urdf_model.dh_to_urdf_cfg(np.zeros(7))


def test_urdf_flange_equals_dh_flange(urdf) -> None:
    """yourdfpy FK of ``tool0`` (and of ``wrist_3_link``) = DH flange, ≥ 200 configurations."""
    T_world_root = urdf_model.T_world_urdfroot()
    for q in _random_qs(250, seed=1):
        T_dh = fk_flange(q)
        T_urdf = urdf_model.urdf_flange_pose(urdf, q)  # via tool0
        T_via_wrist3 = (
            T_world_root
            @ urdf.get_transform(urdf_model.URDF_WRIST3_LINK, urdf_model.URDF_ROOT_LINK)
            @ urdf_model.T_WRIST3_FLANGE
        )
        for T in (T_urdf, T_via_wrist3):
            assert np.max(np.abs(T[:3, 3] - T_dh[:3, 3])) < 1e-6, q
            assert np.max(np.abs(T[:3, :3] - T_dh[:3, :3])) < 1e-6, q


def test_dh_joint_axes_lie_on_urdf_joint_axes(urdf) -> None:
    """For every joint i+1: DH z_i equals the URDF axis (same sign) and o_i lies on it.

    This checks that the two models agree link by link (zeros and directions of every joint),
    not only at the flange.
    """
    T_world_root = urdf_model.T_world_urdfroot()
    for q in _random_qs(60, seed=2):
        urdf.update_cfg(urdf_model.dh_to_urdf_cfg(q))
        ak = axes_and_flange(q)
        for i, name in enumerate(urdf_model.URDF_JOINT_NAMES):
            joint = urdf.joint_map[name]
            # The joint frame is the child link frame (a revolute joint turns about its axis).
            T = T_world_root @ urdf.get_transform(joint.child, urdf_model.URDF_ROOT_LINK)
            axis = T[:3, :3] @ (joint.axis / np.linalg.norm(joint.axis))
            point = T[:3, 3]
            np.testing.assert_allclose(ak.z[i], axis, atol=1e-9)
            dist = np.linalg.norm(np.cross(ak.o[i] - point, axis))
            assert dist < 1e-9, (name, q, dist)


def test_joint_limits_match_urdf(urdf) -> None:
    """Position limits equal the URDF's (±2π, elbow ±π; the file rounds π to 12 digits).

    Speed limits differ: the URDF says 3.15 rad/s (base, shoulder, elbow) and 3.2 rad/s
    (wrists); ``QD_MAX_RAD_S`` uses the data-sheet 180 °/s = π rad/s, which is the stricter.
    """
    lower = np.array([urdf.joint_map[n].limit.lower for n in JOINT_NAMES])
    upper = np.array([urdf.joint_map[n].limit.upper for n in JOINT_NAMES])
    velocity = np.array([urdf.joint_map[n].limit.velocity for n in JOINT_NAMES])
    np.testing.assert_allclose(Q_MIN_RAD, lower, atol=1e-10)
    np.testing.assert_allclose(Q_MAX_RAD, upper, atol=1e-10)
    np.testing.assert_allclose(velocity, [3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
    assert np.all(velocity >= QD_MAX_RAD_S)


def test_dh_parameters_match_urdf_geometry() -> None:
    """The URDF's link offsets reproduce the DH lengths (UR's published values)."""
    # Shoulder offset − elbow offset + wrist-1 length (URDF y offsets) = d4.
    assert abs(0.13585 - 0.1197 + 0.093 - ur5.D_M[3]) < 1e-12
    assert ur5.D_M[0] == 0.089159 and ur5.D_M[4] == 0.09465 and ur5.D_M[5] == 0.0823
    assert ur5.A_M[1] == -0.425 and ur5.A_M[2] == -0.39225


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # trimesh API used by yourdfpy
def test_load_with_meshes() -> None:
    """Mesh paths resolve to files on disk and the meshes load (what a viser scene needs)."""
    u = urdf_model.load_ur5_urdf(load_meshes=True, load_collision_meshes=True)
    handler = urdf_model.make_filename_handler()
    visual = urdf_model.mesh_filenames(u)
    collision = urdf_model.mesh_filenames(u, collision=True)
    assert len(visual) == 7 and len(collision) == 7
    for fname in visual + collision:
        assert fname.startswith("package://example-robot-data/")
        assert Path(handler(fname)).is_file(), fname
    assert len(u.scene.geometry) >= 7  # the .dae files hold several sub-meshes each
    assert len(u.collision_scene.geometry) >= 7  # + the ee_link box
    # Placed with T_world_urdfroot at q = 0 the arm lies along −x of our world, reaching
    # ~0.82 m (flange at x = a2 + a3 = −0.817 m) plus the wrist-3 mesh.
    u.update_cfg(urdf_model.dh_to_urdf_cfg(np.zeros(6)))
    bounds = u.scene.bounds @ urdf_model.T_world_urdfroot()[:3, :3].T  # corners, world frame
    assert -0.9 < bounds[:, 0].min() < -0.8
