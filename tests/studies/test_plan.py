"""``serve --plan DIR``: the plan loaded from a reach study, ``GET /api/v1/plan`` and the scene's
voxels coloured by what the docked hole holds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.api.conftest import TOKEN, Live
from tests.studies.conftest import Done
from tests.support.wait import wait_until
from workstation.api import ApiServer, create_app
from workstation.scene.plan_view import HELD_RGB, NOT_HELD_RGB, UNPLANNED_RGB, PlanView, plan_colors
from workstation.service.control_service import ControlService
from workstation.studies import PlanError, load_plan


def test_the_plan_names_the_best_hole_and_keeps_each_holes_voxels(small_reach: Done) -> None:
    plan = load_plan(small_reach.out)
    assert plan["best"] == {"hole": "hole_1", "insertion_m": 0.04, "coverage": 1.0}
    assert plan["hole_ranking"] == ["hole_1", "hole_2"] and plan["lesion_hole"] == "hole_1"
    assert [c["rank"] for c in plan["cases"]] == [1, 2]
    for row in small_reach.rows:
        v = plan["voxels"][row["hole"]]
        assert v["reachable"] == row["reachable"] and v["points_m"] == row["voxels_m"]
    json.dumps(plan)  # plain data, as the API and the scene take it


def test_a_folder_without_a_reach_study_is_refused_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(PlanError, match="holds no study"):
        load_plan(tmp_path)
    (tmp_path / "summary.json").write_text(json.dumps({"kind": "robustness"}))
    with pytest.raises(PlanError, match="holds a robustness study, not a reach plan"):
        load_plan(tmp_path)
    (tmp_path / "summary.json").write_text(json.dumps({"kind": "reach"}))
    with pytest.raises(PlanError, match="no results.parquet"):
        load_plan(tmp_path)
    out = subprocess.run(
        [sys.executable, "-m", "workstation", "serve", "--plan", str(tmp_path), "--port", "0", "--api-port", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == f"error: --plan: {tmp_path} has no results.parquet (the study finished no case)"


def test_get_plan_answers_the_recommendation_and_the_docked_holes_coverage(small_reach: Done) -> None:
    svc = ControlService(rate_hz=125.0, hole_index=1)
    svc.start()
    app = create_app(svc, TOKEN, watchdog=False)
    server = ApiServer(app, "127.0.0.1", 0)
    server.start()
    try:
        live = Live(svc, server)
        missing = live.call("GET", "/plan")
        assert missing.status == 404 and "no reach plan is loaded" in missing.body["detail"]
        app.state.plan = load_plan(small_reach.out)
        got = live.call("GET", "/plan")
        assert got.status == 200, got.body
        body = got.body
        assert body["best"]["hole"] == "hole_1" and body["hole_ranking"] == ["hole_1", "hole_2"]
        assert body["docked_hole"] == "hole_2"
        other = small_reach.rows[1]
        assert body["current"] == {"hole": "hole_2", "insertion_m": 0.04, "coverage": other["coverage"]}
        assert "voxels" not in body
        assert live.call("GET", "/plan", token="wrong").status == 401
    finally:
        server.stop()
        svc.stop()


def test_plan_colors() -> None:
    c = plan_colors([True, False], 2)
    assert c.dtype == np.uint8 and c.tolist() == [list(HELD_RGB), list(NOT_HELD_RGB)]
    assert plan_colors(None, 3).tolist() == [list(UNPLANNED_RGB)] * 3


def test_the_scene_colours_the_voxels_for_the_docked_hole_and_follows_a_redock(small_reach: Done) -> None:
    import viser

    plan = load_plan(small_reach.out)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    svc = ControlService(rate_hz=125.0)
    svc.start()
    view = PlanView(server, svc, plan, poll_s=0.05)
    view.start()
    try:
        held = np.array(HELD_RGB, dtype=np.uint8)
        assert view.shown == "hole_1"
        assert np.all(view.cloud.colors == held), "hole_1 holds the whole lesion: all green"
        assert "Recommended: **hole_1** at 40 mm (100 % of the lesion)" in view.text.content
        svc.take_control("t")
        svc.redock("t", 1)
        wait_until(lambda: view.shown == "hole_2", 10, "the view to follow the redock", poll_s=0.05)
        want = plan_colors(plan["voxels"]["hole_2"]["reachable"], len(view.points))
        assert np.array_equal(view.cloud.colors, want)
        assert np.any(np.all(view.cloud.colors == np.array(NOT_HELD_RGB, dtype=np.uint8), axis=1))
        assert "Docked in hole_2:" in view.text.content
    finally:
        view.stop()
        svc.stop()
        server.stop()
