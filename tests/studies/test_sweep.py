"""Studies on a real Ray: local with 2 workers, a two-node cluster, a killed run resumed, Ctrl-C,
and a failing case recorded without stopping the study."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.studies.conftest import Done, outcome, results, small_reach_study, small_reach_toml
from tests.support.wait import wait_until
from workstation.headless import SEED_SCENARIO
from workstation.studies import StudyError, parse_study, run_study


def test_a_small_reach_study_on_two_local_workers(small_reach: Done) -> None:
    s, rows = small_reach.summary, small_reach.rows
    assert s["engine"] == "ray" and s["ray_version"].startswith("2.")
    assert (s["workers"], s["nodes"], s["cases"], s["finished"], s["failed"]) == (2, 1, 2, 2, 0)
    assert [r["hole"] for r in rows] == ["hole_1", "hole_2"]
    own, other = rows
    assert own["coverage"] == 1.0 and own["n_voxels"] == 57
    assert 0.5 < other["coverage"] < 1.0
    assert len(other["unreachable_m"]) == other["n_voxels"] - other["n_reachable"]
    assert {r for r, ok in zip(other["refused_by"], other["reachable"], strict=True) if not ok} == {"workspace"}
    assert s["best"]["hole"] == "hole_1" and s["hole_ranking"] == ["hole_1", "hole_2"]
    assert s["lesion_hole"] == "hole_1"
    out = small_reach.out
    csv = (out / "summary.csv").read_text().splitlines()
    assert csv[0].startswith("rank,hole,insertion_m,status,coverage")
    assert csv[1].startswith("1,hole_1,0.04,ok,1.0")
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["engine"] == "ray" and on_disk["workers"] == 2
    assert 0 < on_disk["ray_start_s"] < on_disk["wall_s"] and 0 < on_disk["tasks_wall_s"] < on_disk["wall_s"]
    report = (out / "report.html").read_text()
    assert "data:image/png;base64," in report and "hole_2" in report


def test_the_same_study_on_a_two_node_cluster_gives_the_same_results(small_reach: Done, tmp_path: Path) -> None:
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        address = cluster.address
        summary = run_study(small_reach_study(), tmp_path, address=address, quiet=True)
    finally:
        cluster.shutdown()
    rows = results(tmp_path)
    assert summary["nodes"] == 2 and summary["address"] == address
    assert len({n for r in rows for n in r["nodes"]}) == 2, "both nodes ran tasks"
    assert outcome(rows) == outcome(small_reach.rows)


def _descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out: set[int] = set()
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pids: set[int]) -> set[int]:
    live = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            live.add(p)
    return live


def _start_sweep(study: Path, out: Path, workers: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "workstation",
            "sweep",
            str(study),
            "--out",
            str(out),
            "--workers",
            str(workers),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _first_part(out: Path) -> bool:
    return any((out / "parts").glob("*/*.json")) or any((out / "cases").glob("*.json"))


def _reap(proc: subprocess.Popen[str], tree: set[int]) -> set[int]:
    """Wait for the driver and the Ray processes it started to go; kill (and return) any left over."""
    proc.wait(timeout=60)
    try:
        wait_until(lambda: not _alive(tree), 30, "the sweep's Ray processes to exit", poll_s=0.2)
    except AssertionError:
        left = _alive(tree)
        for p in left:
            os.kill(p, signal.SIGKILL)
        return left
    return set()


def _sweep_to_its_first_part(tmp_path: Path) -> tuple[subprocess.Popen[str], Path, set[int]]:
    """A one-worker sweep of the small reach study, once its first chunk is saved: the process, its
    output folder and every process it started (for the reaping)."""
    out = tmp_path / "out"
    proc = _start_sweep(small_reach_toml(tmp_path / "small.toml"), out, 1)
    tree: set[int] = set()

    def part_saved() -> bool:
        tree.update(_descendants(proc.pid))
        return _first_part(out)

    wait_until(part_saved, 120, "the first finished chunk", poll_s=0.02)
    tree.update(_descendants(proc.pid))
    return proc, out, tree


def test_a_killed_run_resumes_and_gives_the_same_results(small_reach: Done, tmp_path: Path) -> None:
    proc, out, tree = _sweep_to_its_first_part(tmp_path)
    os.killpg(proc.pid, signal.SIGKILL)
    left = _reap(proc, tree)
    assert not left, f"processes left by the killed sweep: {left}"
    assert not (out / "results.parquet").exists()

    # Without --resume the folder is not touched.
    with pytest.raises(StudyError, match="already holds a study's results: --resume"):
        run_study(small_reach_study(), out, workers=2, quiet=True)
    summary = run_study(small_reach_study(), out, workers=2, resume=True, quiet=True)
    assert 0 < summary["tasks_run"] < 8, summary
    assert outcome(results(out)) == outcome(small_reach.rows)
    assert not (out / "parts").exists()


def test_ctrl_c_stops_the_workers_and_keeps_what_finished(tmp_path: Path) -> None:
    proc, out, tree = _sweep_to_its_first_part(tmp_path)
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGINT)
    rc = proc.wait(timeout=60)
    stopped_s = time.monotonic() - t0
    err = proc.stderr.read() if proc.stderr else ""
    left = _reap(proc, tree)
    assert rc == 130, err
    assert "interrupted: kept" in err and "--resume continues" in err
    assert not left, f"processes left after Ctrl-C: {left}"
    assert stopped_s < 30
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["finished"] < 2
    kept = list((out / "parts").glob("*/*.json")) + list((out / "cases").glob("*.json"))
    assert kept, "the finished chunks are kept for --resume"


def test_a_failing_case_is_recorded_and_the_study_goes_on(tmp_path: Path) -> None:
    bad = json.loads(SEED_SCENARIO.read_text())
    bad["name"] = "too_deep"
    bad["path_m"] = [[x, y, z - 0.2] for x, y, z in bad["path_m"]]  # 20 cm below the lesion: out of reach
    (tmp_path / "too_deep.json").write_text(json.dumps(bad))
    study = parse_study(
        {"kind": "robustness", "seed": 7, "robustness": {"scenarios": ["random", "too_deep.json"], "runs": 1}},
        tmp_path,
    )
    summary = run_study(study, tmp_path / "out", workers=2, quiet=True)
    rows = results(tmp_path / "out")
    assert (summary["cases"], summary["finished"], summary["failed"]) == (2, 2, 1)
    ok, failed = rows
    assert ok["status"] == "ok" and ok["scenario"] == "random" and ok["tip_error_max_m"] < 1e-3
    assert ok["path_length_m"] > 0.01 and ok["held_frames"] == 0
    assert failed["status"] == "failed" and failed["scenario"] == "too_deep"
    assert "out of reach" in failed["error"] and failed["tip_error_mean_m"] is None
    table = (tmp_path / "out" / "summary.csv").read_text().splitlines()
    assert table[0].startswith("scenario,sensor,runs,failed,tip_error_mean_mean_m")
    assert any(line.startswith("too_deep,none,1,1,") for line in table[1:])
    # Seeded per case: one worker gives the same rows.
    run_study(study, tmp_path / "one", workers=1, quiet=True)
    assert outcome(results(tmp_path / "one")) == outcome(rows)


def test_worlds_reach_the_runs_a_files_own_unchanged_and_the_studys_per_run(tmp_path: Path) -> None:
    """A scenario file's own world gives exactly what ``headless.run`` of the file gives; the study's
    realistic world reaches each run of the random set with its seed and sensor, and the EM
    tracker's feedback shows in the error (issue 14's world)."""
    from workstation.headless import load_scenario, run

    worlds = SEED_SCENARIO.parent / "worlds"
    spec = {"scenarios": [str(worlds / "seed_em.json"), "random"], "sensors": ["none", "em"], "world": "realistic"}
    study = parse_study({"kind": "robustness", "robustness": spec}, tmp_path)
    summary = run_study(study, tmp_path / "out", workers=2, quiet=True)
    rows = {(r["scenario"], r["sensor"]): r for r in results(tmp_path / "out")}
    assert (summary["cases"], summary["failed"]) == (3, 0)

    direct, _ = run(load_scenario(worlds / "seed_em.json"))
    own = rows[("seed_em", "scenario")]
    for key in ("tip_error_mean_m", "tip_error_max_m", "held_frames", "wall_contact_frames", "true_rcm_dist_max_m"):
        assert own[key] == getattr(direct, key), key

    none, em = rows[("random", "none")], rows[("random", "em")]
    w_none, w_em = json.loads(none["world"]), json.loads(em["world"])
    assert w_none["preset"] == w_em["preset"] == "realistic" and w_none["seed"] == w_em["seed"] == none["seed"]
    assert w_none["sensor"] == {"kind": "none"} and w_em["sensor"]["noise_m"] == 0.00025
    assert none["wall_contact_frames"] is not None and em["wall_contact_frames"] is not None
    assert em["tip_error_mean_m"] < none["tip_error_mean_m"] / 3
    table = (tmp_path / "out" / "summary.csv").read_text().splitlines()
    assert "wall_contact_frames" in table[0] and "wall_contact_runs" in table[0]
