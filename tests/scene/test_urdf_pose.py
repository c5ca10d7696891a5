"""The fast URDF poser gives the same frame poses as ViserUrdf.update_cfg."""

from __future__ import annotations

import numpy as np
import pytest
import viser
from viser.extras import ViserUrdf

from workstation.kinematics import urdf_model
from workstation.kinematics.ur5 import Q_MAX_RAD, Q_MIN_RAD
from workstation.scene.urdf_pose import UrdfPoser, quat_mul, wxyz_from_matrix


def _same_rotation(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(abs(abs(float(np.dot(a, b))) - 1.0) < 1e-9)  # q and −q are the same rotation


def _rot(wxyz: np.ndarray) -> np.ndarray:
    return viser.transforms.SO3(np.asarray(wxyz)).as_matrix()


def test_quaternion_helpers_match_viser() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = viser.transforms.SO3.from_rpy_radians(*rng.uniform(-np.pi, np.pi, 3)).as_matrix()
        np.testing.assert_allclose(_rot(wxyz_from_matrix(R)), R, atol=1e-12)
        S = viser.transforms.SO3.from_rpy_radians(*rng.uniform(-np.pi, np.pi, 3)).as_matrix()
        np.testing.assert_allclose(_rot(quat_mul(wxyz_from_matrix(R), wxyz_from_matrix(S))), R @ S, atol=1e-12)


@pytest.fixture(scope="module")
def server() -> viser.ViserServer:
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def test_poses_equal_update_cfg(server: viser.ViserServer) -> None:
    urdf = urdf_model.load_ur5_urdf(load_meshes=True)
    reference = ViserUrdf(server, urdf, root_node_name="/ref")
    fast = ViserUrdf(server, urdf_model.load_ur5_urdf(load_meshes=True), root_node_name="/fast")
    poser = UrdfPoser(fast)
    rng = np.random.default_rng(7)
    for _ in range(20):
        cfg = urdf_model.dh_to_urdf_cfg(rng.uniform(Q_MIN_RAD, Q_MAX_RAD))
        reference.update_cfg(cfg)
        poser.update(cfg)
        for a, b in zip(reference._joint_frames, fast._joint_frames, strict=True):
            assert _same_rotation(np.asarray(a.wxyz), np.asarray(b.wxyz))
            np.testing.assert_allclose(a.position, b.position, atol=1e-12)
