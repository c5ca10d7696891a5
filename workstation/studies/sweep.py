"""``workstation sweep STUDY.toml --out DIR``: expand the study into cases, run the unfinished ones
on Ray (``engine``), and write the tables (``outputs``) from every finished case in ``DIR``.

An output folder that already holds results is refused unless ``--resume`` (nothing is
overwritten by accident); with it, the cases whose inputs hash to a finished case are skipped.
Failed cases are rows with their error, never fatal; Ctrl-C keeps what finished (exit 130).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from workstation.core import DEFAULT_ANATOMY
from workstation.kinematics import SnakeModel, load_default
from workstation.studies import cases as cases_mod
from workstation.studies import outputs
from workstation.studies.engine import EngineError, RunInfo, StudyInterrupted, run_tasks
from workstation.studies.progress import Progress
from workstation.studies.store import Store
from workstation.studies.study import Study, StudyError, load_study


def default_workers() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _warm_up(snake: SnakeModel) -> None:
    """Load (or compile, once per checkout) the control step here, before local workers start, so
    they load it from the cache instead of compiling it side by side."""
    import numpy as np

    from workstation.control import Controller
    from workstation.kinematics import RobotModel

    Controller(RobotModel(snake), np.array([0.45, 0.1, 0.1]), np.array([0.0, 0.0, -1.0]))


def run_study(
    study: Study,
    out: str | Path,
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    quiet: bool = False,
    snake: SnakeModel | None = None,
) -> dict[str, Any]:
    """Run ``study`` into ``out``; returns ``summary.json``'s content (``interrupted`` True after
    Ctrl-C, with the finished cases written). Raises ``StudyError`` / ``EngineError``."""
    t0 = time.perf_counter()
    out_dir = Path(out)
    store = Store(out_dir)
    if store.holds_results() and not resume:
        raise StudyError(f"{out_dir} already holds a study's results: --resume to continue it, or another --out")
    if workers is not None and workers < 1:
        raise StudyError(f"--workers must be at least 1, got {workers}")
    snake = snake or load_default()
    shared: Any
    if study.kind == "reach":
        shared = cases_mod.reach_context(study, snake)
        cases = cases_mod.reach_cases(study, shared)
    else:
        shared = snake
        cases = cases_mod.robustness_cases(study, snake)
    out_dir.mkdir(parents=True, exist_ok=True)
    finished = store.finished_ids()
    for c in cases:
        if c.done is not None and c.case_id not in finished:
            store.save_case(c.done)
            finished.add(c.case_id)
    resumed = sum(1 for c in cases if c.case_id in finished and c.done is None)
    todo = [c for c in cases if c.case_id not in finished]
    progress = Progress(study.name, len(cases), len(cases) - len(todo), quiet=quiet)
    # The driver's warm-up runs beside Ray's start (a thread), and Ray stops while the tables are
    # written: both are fixed costs of every sweep, ~2 s of a small study's wall time.
    warm = _WarmUp(snake) if todo and address is None else None
    interrupted = False
    try:
        info = run_tasks(
            study.kind,
            todo,
            shared,
            store,
            workers or (None if address else default_workers()),
            address,
            progress,
            prepare=None if warm is None else warm.result,
            background_shutdown=True,
        )
    except StudyInterrupted:
        interrupted = True
        info = RunInfo("", address or "local", workers or 0, 0, 0.0, 0)
    finally:
        if warm is not None:
            warm.join()
    try:
        store.tidy()
        rows = [r for c in cases if (r := store.case(c.case_id)) is not None]
        return _write_outputs(study, rows, out_dir, info, len(cases), resumed, interrupted, t0)
    finally:
        info.wait_closed()


class _WarmUp:
    """``_warm_up`` on a thread; ``result()`` waits for it and raises what it raised."""

    def __init__(self, snake: SnakeModel) -> None:
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(snake,), name="sweep-warm-up", daemon=True)
        self.thread.start()

    def _run(self, snake: SnakeModel) -> None:
        try:
            _warm_up(snake)
        except BaseException as exc:  # noqa: BLE001 - handed to result()
            self.error = exc

    def join(self) -> None:
        self.thread.join()

    def result(self) -> None:
        self.join()
        if self.error is not None:
            raise self.error


def _ray_version() -> str:
    try:
        from importlib.metadata import version

        return version("ray")
    except Exception:  # noqa: BLE001 - only for the record
        return "unknown"


def _write_outputs(
    study: Study,
    rows: list[dict[str, Any]],
    out_dir: Path,
    info: RunInfo,
    n_cases: int,
    resumed: int,
    interrupted: bool,
    t0: float,
) -> dict[str, Any]:
    """Write the tables; ``summary.json`` last, its ``wall_s`` from ``t0`` (``perf_counter``) to then."""
    summary: dict[str, Any] = {
        "engine": "ray",
        "ray_version": info.ray_version or _ray_version(),
        "study": study.name,
        "kind": study.kind,
        "address": info.address,
        "workers": info.workers,
        "nodes": info.nodes,
        "cases": n_cases,
        "finished": len(rows),
        "failed": sum(1 for r in rows if r["status"] == "failed"),
        "resumed": resumed,
        "tasks_run": info.tasks_run,
        "interrupted": interrupted,
        "ray_start_s": round(info.ray_start_s, 3),
        "tasks_wall_s": round(info.tasks_wall_s, 3),
    }
    if study.kind == "reach":
        lesion_hole = DEFAULT_ANATOMY.holes()[DEFAULT_ANATOMY.lesion_hole].name
        table, extra = outputs.reach_summary(rows, lesion_hole)
        summary.update(extra, undockable=sum(1 for r in rows if r["status"] == "undockable"))
        assert study.reach is not None
        summary["voxel_m"] = study.reach.voxel_m
    else:
        table = outputs.robustness_summary(rows)
    if rows:
        outputs.write_parquet(rows, out_dir / "results.parquet")
    outputs.write_csv(table, out_dir / "summary.csv")
    outputs.write_report(study.kind, rows, table, summary, out_dir / "report.html")
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    outputs.write_json(summary, out_dir / "summary.json")
    summary["table"] = table
    return summary


def _print_table(kind: str, table: list[dict[str, Any]]) -> None:
    if kind == "reach":
        print(f"{'rank':>4}  {'hole':<8} {'insertion':>9}  {'coverage':>8}  {'held':>9}  {'tilt mean':>9}  status")
        for r in table:
            cov = "" if r["coverage"] is None else f"{100 * r['coverage']:.1f} %"
            tilt = "" if r["tilt_mean_deg"] is None else f"{r['tilt_mean_deg']:.1f}°"
            held = f"{r['n_reachable']}/{r['n_voxels']}"
            rank = "" if r["rank"] is None else str(r["rank"])
            status = r["status"] + (f": {r['error']}" if r["error"] else "")
            depth = f"{r['insertion_m'] * 1000:>6.1f} mm"
            print(f"{rank:>4}  {r['hole']:<8} {depth}  {cov:>8}  {held:>9}  {tilt:>9}  {status}")
        return
    head = f"{'scenario':<20} {'sensor':<6} {'runs':>5} {'failed':>6}"
    print(f"{head}  {'mean err p50/p90 [mm]':>22}  {'max err p90/max [mm]':>21}")
    for r in table:

        def mm(v: float | None) -> str:
            return "-" if v is None else f"{v * 1000:.4f}"

        mean = f"{mm(r['tip_error_mean_p50_m'])} / {mm(r['tip_error_mean_p90_m'])}"
        mx = f"{mm(r['tip_error_max_p90_m'])} / {mm(r['tip_error_max_max_m'])}"
        print(f"{r['scenario'][:20]:<20} {r['sensor']:<6} {r['runs']:>5} {r['failed']:>6}  {mean:>22}  {mx:>21}")


def main_sweep(study_path: str, out: str, workers: int | None, address: str | None, resume: bool) -> int:
    """CLI entry: run the study, print its table; one-line errors with exit 2, Ctrl-C exit 130."""
    try:
        study = load_study(study_path)
        summary = run_study(study, out, workers=workers, address=address, resume=resume)
    except (StudyError, EngineError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: cannot write the study's outputs to {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    _print_table(study.kind, summary["table"])
    if summary["kind"] == "reach" and summary.get("best"):
        b = summary["best"]
        print(
            f"best: {b['hole']} at {b['insertion_m'] * 1000:g} mm ({100 * b['coverage']:.1f} % of the lesion); "
            f"holes ranked {', '.join(summary['hole_ranking'])} (the lesion lies behind {summary['lesion_hole']})"
        )
    failed = f", {summary['failed']} failed (their errors are in summary.csv)" if summary["failed"] else ""
    print(
        f"{summary['finished']}/{summary['cases']} cases{failed}; Ray {summary['ray_version']}, "
        f"{summary['workers']} workers; {summary['wall_s']:.1f} s; wrote {out}/results.parquet, summary.csv, "
        "summary.json, report.html"
    )
    if summary["interrupted"]:
        print(f"interrupted: kept {summary['finished']} finished cases; --resume continues", file=sys.stderr)
        return 130
    return 0
