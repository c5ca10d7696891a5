"""The REST raster example's path lies on the lesion and within the tool's reach from hole 1."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np

from workstation.control.controller import ControllerSettings
from workstation.control.workspace import ToolWorkspace
from workstation.core.anatomy import DEFAULT_ANATOMY
from workstation.kinematics.coupled import RobotModel
from workstation.kinematics.snake import load_default

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "01_rest_raster.py"


def test_raster_is_on_the_lesion_and_reachable() -> None:
    spec = importlib.util.spec_from_file_location("rest_raster", EXAMPLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    pts = mod.raster_over_lesion()
    assert pts.shape == (84, 3) and np.all(np.isfinite(pts))
    np.testing.assert_allclose(DEFAULT_ANATOMY.project_to_lesion(pts), pts, atol=1e-12)
    robot = RobotModel(load_default())
    hole = DEFAULT_ANATOMY.holes()[0]
    ws = ToolWorkspace(
        robot.snake,
        robot.tool,
        np.asarray(hole.point_m),
        np.asarray(hole.axis),
        math.radians(ControllerSettings().entry_cone_deg),
    )
    assert ws.check_path(pts) == []
    assert mod.__doc__.splitlines()[0].startswith("Raster the lesion surface")
