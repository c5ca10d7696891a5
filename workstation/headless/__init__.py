"""Headless runs: scenario files, ``simulate`` (dock, approach and track against the physical
snake, ``frames.csv``), ``simulate --record`` and random scenarios for the benchmarks.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "SEED_SCENARIO": "scenario",
    "Scenario": "scenario",
    "ScenarioError": "scenario",
    "SimulationError": "simulate",
    "load_scenario": "scenario",
    "load_world": "scenario",
    "main_characterize": "characterize",
    "main_simulate": "simulate",
    "parse_scenario": "scenario",
    "random_scenario": "random_scenarios",
    "record_simulation": "record",
    "parse_world": "scenario",
    "run": "simulate",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.headless.characterize import main_characterize
    from workstation.headless.random_scenarios import random_scenario
    from workstation.headless.record import record_simulation
    from workstation.headless.scenario import (
        SEED_SCENARIO,
        Scenario,
        ScenarioError,
        load_scenario,
        load_world,
        parse_scenario,
        parse_world,
    )
    from workstation.headless.simulate import SimulationError, main_simulate, run
