"""The live loop in a simulated world (``serve --world``): docking by hand registers the hole, the
EM tracker's samples correct the tip the loop tracks, and the world stays with the drivers."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support.wait import wait_until
from workstation.app.cli import main
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.hardware.sim import world_robot
from workstation.kinematics import RobotModel, load_default
from workstation.kinematics.world import REALISTIC
from workstation.service.control_service import ControlService
from workstation.service.docking import docked_q
from workstation.service.errors import ServiceError
from workstation.service.loop_process import ControlProcess

A = "browser-1"


@pytest.fixture(scope="module")
def q_nominal() -> np.ndarray:
    return docked_q(DEFAULT_ANATOMY.lesion_hole)


def _service(q_nominal: np.ndarray, **kw: Any) -> ControlService:
    robot, _ = world_robot(REALISTIC, np.asarray(DEFAULT_ANATOMY.cup_center_m), q_nominal, RobotModel(load_default()))
    return ControlService(rate_hz=125.0, robot_io=robot, **kw)


def test_docking_by_hand_registers_the_hole_where_the_model_puts_the_shaft(q_nominal: np.ndarray) -> None:
    svc = _service(q_nominal, pivot_poses=0)
    snap = svc.tick()
    hole = svc.holes[svc._hole_index]
    assert float(np.linalg.norm(np.asarray(snap.rcm_m) - np.asarray(hole.point_m))) > 0.3e-3  # not the drawn hole
    assert snap.rcm_distance_m < 0.05e-3  # but the shaft passes its registered RCM point (to the encoder noise)
    assert float(np.linalg.norm(np.asarray(snap.q) - q_nominal)) > 1e-4  # docked by hand, not by the nominal IK
    svc.take_control(A)
    svc.enable(A)  # the enable check measures from the registered point


def _true_shaft_from_hole_max(q_nominal: np.ndarray, pivot_poses: int) -> float:
    """The largest distance [m] of the *true* shaft from the *true* hole while the loop moves the
    tip 3 mm sideways and back (real time, ~2 s)."""
    robot, world = world_robot(
        REALISTIC, np.asarray(DEFAULT_ANATOMY.cup_center_m), q_nominal, RobotModel(load_default())
    )
    svc = ControlService(rate_hz=125.0, robot_io=robot, pivot_poses=pivot_poses)
    hole = world.world.true_point(np.asarray(svc.holes[svc._hole_index].point_m))
    svc.take_control(A)
    svc.enable(A)
    snap = svc.tick()
    axis = np.asarray(snap.entry_axis)
    side = np.cross(axis, [0.0, 1.0, 0.0])
    start = np.asarray(snap.tip_m)
    worst = 0.0
    for target in (start + 0.003 * side / np.linalg.norm(side), start):
        svc.set_target(A, target)
        t_end = time.perf_counter() + 1.0
        while time.perf_counter() < t_end:
            svc.heartbeat(A)
            svc.tick()
            worst = max(worst, world.world.hole_distance(world.plant.q_true, hole))
            time.sleep(svc.period_s)
    return worst


def test_docking_by_hand_pivots_the_shaft_and_calibrates_the_tool(q_nominal: np.ndarray) -> None:
    """The default: 8 poses tilted 30° around the hole's axis, all held in this world; the RCM is the
    fitted pivot point, the tool model moved onto it, and the true shaft stays in the true hole
    (within half a millimetre) while the loop moves the tip."""
    svc = _service(q_nominal)
    fit = svc.pivot
    assert fit is not None and fit.poses == 9  # the docked pose and the 8 tilts
    assert fit.residual_rms_m < 0.5e-3
    np.testing.assert_allclose(svc.snapshot().rcm_m, fit.p_world_m)
    assert float(np.linalg.norm(svc.model.tool.mount_offset_m)) > 0.5e-3  # the world's mount error, found
    assert _true_shaft_from_hole_max(q_nominal, 8) < 0.5e-3


def test_pivot_settings_out_of_range_are_refused() -> None:
    with pytest.raises(ServiceError, match="pivot_poses"):
        ControlService(rate_hz=125.0, pivot_poses=2)
    with pytest.raises(ServiceError, match="pivot_tilt_deg"):
        ControlService(rate_hz=125.0, pivot_tilt_deg=60.0)


def test_the_loop_corrects_the_tip_it_tracks_from_the_em_tracker(q_nominal: np.ndarray) -> None:
    svc = _service(q_nominal, pivot_poses=0)  # the model's mount error uncalibrated: millimetres off
    svc.take_control(A)
    svc.enable(A)
    snap = svc.tick()
    axis = np.asarray(snap.entry_axis)
    side = np.cross(axis, [0.0, 1.0, 0.0])
    target = np.asarray(snap.tip_m) + 0.002 * side / np.linalg.norm(side)
    svc.set_target(A, target)
    t_end = time.perf_counter() + 10.0  # ~1 s on a quiet machine; under load the periods come late
    near = 0
    while time.perf_counter() < t_end and near < 25:  # real time: the world's clock is the loop's
        svc.heartbeat(A)  # the holder keeps saying so (the deadman)
        snap = svc.tick()
        near = near + 1 if float(np.linalg.norm(np.asarray(snap.tip_m) - target)) < 0.5e-3 else 0
        time.sleep(svc.period_s)
    assert snap.feedback.startswith("tip sensor (anatomy)")
    tip, model_tip = np.asarray(snap.tip_m), np.asarray(snap.model_tip_m)
    assert near >= 25, f"the true tip stayed {np.linalg.norm(tip - target) * 1e3:.2f} mm from the target"
    assert float(np.linalg.norm(model_tip - tip)) > 1e-3  # although the model is millimetres off


def test_the_control_process_hands_the_world_to_its_drivers(q_nominal: np.ndarray) -> None:
    proc = ControlProcess(rate_hz=125.0, world=REALISTIC)
    proc.start()
    try:
        snap = wait_until(lambda: (s := proc.snapshot()).feedback.startswith("tip sensor") and s, 20, "tip feedback")
        assert not snap.hardware and snap.rcm_distance_m < 0.3e-3  # the pivot fit's residual at most
        assert proc.docking.startswith("pivot-calibrated at docking: 9 poses, residual 0.2"), proc.docking
    finally:
        proc.stop()


def test_serve_world_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--world", str(tmp_path / "none.json"), "--api-port", "0"]) == 2
    assert capsys.readouterr().err.startswith("error: --world: world file not found")
    hw = tmp_path / "hw.toml"
    hw.write_text("")
    assert main(["serve", "--world", "realistic", "--hardware", str(hw)]) == 2
    assert "cannot be combined with --hardware" in capsys.readouterr().err
    assert main(["serve", "--world", "realistic", "--pivot-poses", "2", "--api-port", "0"]) == 2
    assert capsys.readouterr().err.startswith("error: --pivot-poses must be 0 (none) or 3..24, got 2")
