"""Robustness cases without Ray: seeds, the worlds they carry, the summary per scenario × sensor,
and the progress line."""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path
from typing import Any

import pytest

from workstation.headless import SEED_SCENARIO
from workstation.kinematics import load_default
from workstation.studies import StudyError, cases, outputs, parse_study, robustness
from workstation.studies.progress import Progress


def _seed_scenario() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(SEED_SCENARIO.read_text())
    return data


def test_a_scenarios_own_world_reaches_the_run_unchanged(tmp_path: Path) -> None:
    """A scenario file's world is passed as it is, whatever the study's world and sensors say: one
    case per run, labelled with the scenario's sensor, its scenario the file's byte for byte."""
    own = {"preset": "realistic", "seed": 11, "sensor": {"kind": "em", "noise_m": 0.00025}}
    base = {**_seed_scenario(), "name": "own_world", "world": own}
    frozen = copy.deepcopy(base)
    got = robustness.case_scenario(base, 123, "fbg", {"arm": {"lag_s": 0.01}})
    assert got == frozen and got is not base
    assert base == frozen, "the source is not modified"

    (tmp_path / "w.json").write_text(json.dumps(base))
    spec = {"scenarios": ["w.json"], "sensors": ["none", "em"], "world": "realistic"}
    study = parse_study({"kind": "robustness", "robustness": spec}, tmp_path)
    (case,) = cases.robustness_cases(study, load_default())
    assert case.parts == [(frozen,)]
    assert case.inputs["sensor"] == robustness.OWN_WORLD and case.inputs["seed"] is None
    assert json.loads(case.inputs["world"]) == own


def test_the_studys_world_gets_each_runs_seed_and_each_sensor() -> None:
    table = {"preset": "realistic", "arm": {"lag_s": 0.01}, "sensor": {"noise_m": 0.0001, "rate_hz": 100}}
    before = copy.deepcopy(table)
    w = robustness.case_world(table, 42, "fbg")
    fbg = {"noise_m": 0.0001, "rate_hz": 100, "latency_s": 0.01, "kind": "fbg"}  # the table's keys win
    assert w == {**before, "seed": 42, "sensor": fbg}
    assert table == before
    # A preset's name becomes the table the schema reads the same way, so the run's seed and sensor apply.
    preset = robustness.case_world("realistic", 7, "none")
    assert preset == {"preset": "realistic", "seed": 7, "sensor": {"kind": "none"}}
    # A sensor kind alone is the world docs' sensor of that kind, not the schema's perfect default.
    em = {"kind": "em", "noise_m": 0.00025, "rate_hz": 40.0, "latency_s": 0.02}
    assert robustness.case_world(None, 7, "em") == {"seed": 7, "sensor": em}
    assert robustness.case_world(None, 7, "none") is None
    sc = robustness.case_scenario(_seed_scenario(), 7, "none", None)
    assert "world" not in sc and sc == _seed_scenario()


def test_seeds_depend_on_the_run_not_on_the_sensor_or_the_call() -> None:
    study = parse_study({"kind": "robustness", "seed": 3, "robustness": {"scenarios": ["random"], "runs": 3}})
    a = cases.robustness_cases(study, load_default())
    b = cases.robustness_cases(study, load_default())
    assert [c.case_id for c in a] == [c.case_id for c in b]
    seeds = [c.inputs["seed"] for c in a]
    assert len(set(seeds)) == 3 and all(0 <= s < 2**32 for s in seeds)
    assert [c.parts[0][0]["name"] for c in a] == [c.inputs["case_name"] for c in a]
    other = parse_study({"kind": "robustness", "seed": 4, "robustness": {"scenarios": ["random"], "runs": 3}})
    assert not {c.case_id for c in a} & {c.case_id for c in cases.robustness_cases(other, load_default())}


def test_the_summary_counts_failures_and_wall_contacts_per_scenario_and_sensor() -> None:
    def row(sensor: str, status: str, mean: float | None, mx: float | None, walls: int | None) -> dict[str, Any]:
        return {
            "scenario": "s",
            "sensor": sensor,
            "status": status,
            "error": "" if status == "ok" else "entry: cannot dock",
            "tip_error_mean_m": mean,
            "tip_error_max_m": mx,
            "held_frames": 0 if status == "ok" else None,
            "wall_contact_frames": walls,
        }

    rows = [
        row("em", "ok", 1e-4, 3e-4, 0),
        row("em", "ok", 3e-4, 9e-4, 5),
        row("em", "failed", None, None, None),
        row("none", "ok", 2e-4, 4e-4, None),
    ]
    em, none = outputs.robustness_summary(rows)
    assert (em["sensor"], em["runs"], em["failed"], em["first_error"]) == ("em", 3, 1, "entry: cannot dock")
    assert em["tip_error_mean_mean_m"] == pytest.approx(2e-4) and em["tip_error_max_max_m"] == 9e-4
    assert (em["wall_contact_frames"], em["wall_contact_runs"]) == (5, 1)
    assert (none["runs"], none["failed"], none["wall_contact_frames"], none["wall_contact_runs"]) == (1, 0, None, None)


def test_the_progress_line_shows_the_bar_and_an_eta_from_the_pace_so_far() -> None:
    out = io.StringIO()
    p = Progress("st", cases=4, cases_done=1, stream=out)
    p.start(6)
    assert "1 of 4 cases already done (resumed)" in out.getvalue()
    assert p.eta_s() is None
    p.ready("Ray")
    p.t_ready -= 10.0  # type: ignore[operator]  # 10 s since Ray was ready ...
    p.tasks_done = 2  # ... for 2 tasks: 5 s a task, 4 left
    assert p.eta_s() == pytest.approx(20.0, abs=0.5)
    p.case_done(failed=True)
    line = p.line()
    assert "[########................] 2/6 tasks, 2/4 cases, 1 failed" in line and "ETA 20 s" in line


def test_runs_of_a_scenario_with_its_own_world_would_repeat_and_are_refused() -> None:
    worlds = SEED_SCENARIO.parent / "worlds"
    with pytest.raises(StudyError, match=r"^robustness.runs: the 3 runs of seed_em.json would all be the same: its"):
        parse_study({"kind": "robustness", "robustness": {"scenarios": ["seed_em.json"], "runs": 3}}, worlds)
    one = parse_study({"kind": "robustness", "robustness": {"scenarios": ["seed_em.json"], "runs": 1}}, worlds)
    assert [label for label, _ in one.scenario_sources()] == ["seed_em"]


def test_a_scenario_naming_a_snake_model_is_refused(tmp_path: Path) -> None:
    (tmp_path / "m.json").write_text(json.dumps({**_seed_scenario(), "snake_model": "model.json"}))
    with pytest.raises(StudyError, match=r"^robustness.scenarios\[0\]: .*m.json: names a snake_model"):
        parse_study({"kind": "robustness", "robustness": {"scenarios": ["m.json"]}}, tmp_path)
