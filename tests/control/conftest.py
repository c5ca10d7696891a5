"""Shared fixtures of the control tests: the seed scenario's entry, docked once per session."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from workstation.control.controller import ControllerSettings
from workstation.control.docking import DockResult, dock
from workstation.headless.scenario import Scenario, load_scenario
from workstation.kinematics.coupled import RobotModel
from workstation.kinematics.snake import load_default

SEED_PATH = Path(__file__).resolve().parents[2] / "assets" / "scenarios" / "seed_lesion.json"


@dataclass(frozen=True)
class Seed:
    """The seed scenario docked: entry point ``r``, unit axis ``n`` and the docked ``q``."""

    scenario: Scenario
    robot: RobotModel
    r: np.ndarray
    n: np.ndarray
    insertion_m: float
    docked: DockResult
    settings: ControllerSettings

    @property
    def q(self) -> np.ndarray:
        return self.docked.q.copy()


@pytest.fixture(scope="session")
def seed() -> Seed:
    sc = load_scenario(SEED_PATH)
    robot = RobotModel(load_default())
    r = np.asarray(sc.entry.point_m, dtype=float)
    n = np.asarray(sc.entry.axis, dtype=float)
    docked = dock(robot, r, n, sc.entry.insertion_m)
    return Seed(sc, robot, r, n, sc.entry.insertion_m, docked, sc.controller_settings())
