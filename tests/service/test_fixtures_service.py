"""Fixtures in the control loop: ``set_fixtures`` (lease, swapped at a period boundary, refused while
the tip is past the new limit), the snapshot's distances and names, a mesh lesion, and all of it
across the process boundary (the lesion pickled to the child, the names through the ring)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support.wait import wait_until
from workstation.control import FixtureSpec, PlaneSpec
from workstation.core import DEFAULT_ANATOMY, anatomy_lesion, ellipsoid_surface
from workstation.service.control_service import ControlService
from workstation.service.docking import docked_q
from workstation.service.errors import NotHolderError, ServiceError
from workstation.service.loop_process import ControlProcess

A = "holder"


@pytest.fixture(scope="module")
def q0() -> list[float]:
    return docked_q(DEFAULT_ANATOMY.lesion_hole).tolist()


def _wall(snap, offset_m: float) -> PlaneSpec:
    """A plane ``offset_m`` from the model tip across the shaft, the tip on its allowed side."""
    n = np.asarray(snap.entry_axis)
    e = np.cross(n, (0.0, 0.0, 1.0))
    e /= np.linalg.norm(e)
    tip = np.asarray(snap.model_tip_m)
    return PlaneSpec(tuple(tip + offset_m * e), tuple(-e))


def test_set_fixtures_lease_swap_and_snapshot(q0: list[float]) -> None:
    svc = ControlService(rate_hz=125.0, q0=q0)
    snap = svc.tick()
    lesion = anatomy_lesion()
    assert snap.tip_outside_lesion_m == pytest.approx(float(lesion.signed_distance(np.asarray(snap.tip_m))[0]))
    assert snap.fixtures == "" and snap.wall_clearance_m == 0.0
    spec = FixtureSpec(planes=(_wall(snap, 0.002), _wall(snap, 0.005)))
    with pytest.raises(NotHolderError):
        svc.set_fixtures(A, spec)
    svc.take_control(A)
    assert svc.set_fixtures(A, spec) is spec
    assert svc.fixtures is spec
    snap = svc.tick()  # swapped in at the period boundary
    assert snap.fixtures == "planes[0],planes[1]"
    assert snap.wall_clearance_m == pytest.approx(0.002, abs=1e-9)
    assert not svc.controller.compiled
    # The docked tip is ~5.5 mm outside the default lesion: tip_in_lesion would pull it back at once.
    with pytest.raises(ServiceError, match="tip_in_lesion: the tip is .* past its limit"):
        svc.set_fixtures(A, FixtureSpec(tip_in_lesion_m=3e-4))
    assert svc.fixtures is spec
    # A plane with the tip on its wrong side likewise.
    with pytest.raises(ServiceError, match="planes: the tip is"):
        svc.set_fixtures(A, FixtureSpec(planes=(_wall(snap, -0.001),)))
    svc.set_fixtures(A, FixtureSpec())
    assert svc.tick().fixtures == ""
    assert svc.controller.compiled == (svc.controller._fused is not None)


def test_a_mesh_lesion_and_fixtures_cross_the_process_boundary(q0: list[float]) -> None:
    """A lesion round the docked tip, given to the child process; tip_in_lesion on from the start."""
    probe = ControlService(rate_hz=125.0, q0=q0).snapshot()
    tip = np.asarray(probe.tip_m)
    lesion = ellipsoid_surface(tip, np.eye(3), [0.012, 0.01, 0.009], name="test lesion")
    spec = FixtureSpec(tip_in_lesion_m=3e-4, planes=(_wall(probe, 0.002),))
    proc = ControlProcess(rate_hz=125.0, q0=q0, lesion=lesion, fixtures=spec)
    try:
        proc.start()
        snap = wait_until(lambda: (s := proc.snapshot()).seq > 2 and s, 10.0, "snapshots from the child")
        assert snap.fixtures == "tip_in_lesion,planes[0]"  # 23 characters: more than the ring's default
        assert snap.tip_outside_lesion_m == pytest.approx(float(lesion.signed_distance(tip)[0]), abs=1e-12)
        assert snap.wall_clearance_m == pytest.approx(0.002, abs=1e-6)
        proc.take_control(A)
        out = proc.set_fixtures(A, FixtureSpec(tip_in_lesion_m=1e-3))
        assert proc.fixtures == out
        wait_until(lambda: proc.snapshot().fixtures == "tip_in_lesion", 5.0, "the new fixtures in the child")
        with pytest.raises(ServiceError, match="past its limit"):
            proc.set_fixtures(A, FixtureSpec(planes=(_wall(proc.snapshot(), -0.002),)))
    finally:
        proc.stop()
