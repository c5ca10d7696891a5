"""Running a study's tasks on Ray: locally inside the command, or on an existing cluster.

Without an address Ray starts in this process with ``workers`` worker processes (no dashboard,
no usage report); with one it joins that cluster. The shared inputs (snake model, settings,
voxels) go once into the object store and every task gets them from there, so a worker needs
only the installed package. Each finished task is saved at once (``store.Store``); a task that
raises or whose worker dies is recorded as a failed case with its error. Ctrl-C cancels the
tasks in flight, stops Ray and keeps what finished (``StudyInterrupted``).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from workstation.studies import reach, robustness
from workstation.studies.cases import Case, reach_row
from workstation.studies.progress import Progress
from workstation.studies.store import Store

#: Object store of a local Ray [bytes]: the inputs are small (a study's voxels are kilobytes).
LOCAL_OBJECT_STORE_BYTES = 256 * 1024 * 1024


class EngineError(RuntimeError):
    """Ray cannot be started or reached."""


class StudyInterrupted(Exception):  # noqa: N818 - not an error: the user asked
    """Ctrl-C: the tasks in flight were cancelled; the finished cases are kept."""


@dataclass
class RunInfo:
    """How the study ran: Ray's version, where, on how many workers and nodes, and how long."""

    ray_version: str
    address: str
    workers: int
    nodes: int
    ray_start_s: float
    tasks_run: int
    #: From the first task sent to the last one finished [s]: the part more workers shorten.
    tasks_wall_s: float = 0.0
    #: Ray stopping in the background after a finished run (``run_tasks(background_shutdown=True)``).
    closing: threading.Thread | None = None

    def wait_closed(self) -> None:
        """Return once Ray has stopped."""
        if self.closing is not None:
            self.closing.join()


def _task(kind: str, shared: Any, args: tuple[Any, ...]) -> dict[str, Any]:
    """One task on a worker: a reach chunk or a robustness run, with its timing and where it ran.

    The first task in a worker process loads the compiled control step (a controller is made);
    later tasks in the same process reuse it."""
    import ray

    t0 = time.perf_counter()
    if kind == "reach":
        entry, start, stop = args
        out = reach.check_chunk(shared, entry, start, stop)
    else:
        (scenario,) = args
        out = robustness.run_case(shared, scenario)
    out["task_s"] = time.perf_counter() - t0
    out["node"] = ray.get_runtime_context().get_node_id()[:12]
    out["pid"] = os.getpid()
    return out


def start_ray(workers: int | None, address: str | None) -> tuple[Any, float]:
    """``(ray, seconds it took)``: a local Ray with ``workers`` CPUs, or the cluster at ``address``."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None:
        # Ray runs its workers at nice 15 by default: behind every ordinary program on a shared
        # machine. The study is the command the user asked for; its workers run at the normal 0.
        os.environ.setdefault("RAY_worker_niceness", "0")
    t0 = time.perf_counter()
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - a runtime dependency
        raise EngineError(f"Ray is not installed ({exc}); pip install ray") from None
    common: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "logging_level": logging.ERROR,
    }
    try:
        if address is None:
            ray.init(address="local", num_cpus=workers, object_store_memory=LOCAL_OBJECT_STORE_BYTES, **common)
        else:
            common.pop("include_dashboard")
            ray.init(address=address, **common)
    except (ConnectionError, RuntimeError, ValueError, OSError) as exc:
        where = "a local Ray" if address is None else f"the Ray cluster at {address}"
        raise EngineError(
            f"cannot start {where}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
        ) from None
    return ray, time.perf_counter() - t0


def _error_text(exc: BaseException) -> str:
    """One line for a task's failure: the worker's exception (not Ray's wrapping) or the crash."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}".rstrip(": ")
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {first}".rstrip(": ")


def run_tasks(
    kind: str,
    cases: list[Case],
    shared: Any,
    store: Store,
    workers: int | None,
    address: str | None,
    progress: Progress,
    on_case: Callable[[dict[str, Any]], None] | None = None,
    prepare: Callable[[], None] | None = None,
    background_shutdown: bool = False,
) -> RunInfo:
    """Run every unfinished task of ``cases`` and save each case as it completes.

    Chunks already in the store are not run again. ``prepare`` runs once Ray is up, before the
    first task (the driver's warm-up, started beside Ray's start). With ``background_shutdown``
    a finished run stops Ray on a thread (``RunInfo.wait_closed``) while the caller writes its
    tables; an interrupted or failed one stops it before returning. Raises ``StudyInterrupted``
    on Ctrl-C (after cancelling the tasks in flight and stopping Ray) and ``EngineError`` if Ray
    cannot start."""
    pending_parts: dict[str, dict[int, dict[str, Any]]] = {}
    todo: list[tuple[Case, int]] = []
    for case in cases:
        have = {k: p for k in range(len(case.parts)) if (p := store.part(case.case_id, k)) is not None}
        pending_parts[case.case_id] = have
        todo += [(case, k) for k in range(len(case.parts)) if k not in have]
    progress.start(len(todo))
    if not todo:
        return RunInfo("", address or "local", workers or 0, 0, 0.0, 0)
    try:
        ray, ray_start_s = start_ray(workers, address)
    except KeyboardInterrupt:
        _shutdown_quietly()
        raise StudyInterrupted() from None
    finished = False
    try:
        if prepare is not None:
            prepare()
        args = (kind, todo, shared, store, workers, address, progress, on_case, pending_parts)
        info = _run_loop(ray, ray_start_s, *args)
        finished = True
    except KeyboardInterrupt:  # in prepare() or between the loop's statements
        raise StudyInterrupted() from None
    finally:
        if not (finished and background_shutdown):
            ray.shutdown()
    if background_shutdown:
        # Stopping a local Ray takes ~1.4 s (each process is sent SIGTERM and waited for in turn).
        # Every ObjectRef died with _run_loop's frame: a ref released after the shutdown would
        # make Ray's core worker end the process.
        info.closing = threading.Thread(target=ray.shutdown, name="ray-shutdown")
        info.closing.start()
    return info


def _run_loop(
    ray: Any,
    ray_start_s: float,
    kind: str,
    todo: list[tuple[Case, int]],
    shared: Any,
    store: Store,
    workers: int | None,
    address: str | None,
    progress: Progress,
    on_case: Callable[[dict[str, Any]], None] | None,
    pending_parts: dict[str, dict[int, dict[str, Any]]],
) -> RunInfo:
    """Submit ``todo`` (at most a window of tasks in flight) and finish each task as it returns."""
    total_cpus = int(ray.cluster_resources().get("CPU", 1))
    n_nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
    n_workers = workers if (address is None or workers is not None) and workers else total_cpus
    window = max(1, n_workers if address is not None and workers is not None else 2 * n_workers)
    remote = ray.remote(num_cpus=1, max_retries=1)(_task)
    shared_ref = ray.put(shared)
    progress.ready(
        f"Ray {ray.__version__} ({address or 'local'}: {n_workers} workers, {n_nodes} node(s)) in {ray_start_s:.1f} s"
    )
    in_flight: dict[Any, tuple[Case, int]] = {}
    queue = list(todo)
    queue.reverse()
    t0 = time.perf_counter()
    try:
        while queue or in_flight:
            while queue and len(in_flight) < window:
                case, k = queue.pop()
                in_flight[remote.remote(kind, shared_ref, case.parts[k])] = (case, k)
            done, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.5)
            for ref in done:
                case, k = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the task's own error or a dead worker
                    result = {"status": "failed", "error": _error_text(exc), "task_s": None}
                _finish(kind, case, k, result, shared, store, pending_parts, progress, on_case)
            progress.tick()
    except KeyboardInterrupt:
        # A local Ray's shutdown ends its workers; cancelling there as well races with tasks that
        # finish meanwhile, which Ray 2.61's core worker can abort the process on ("Tried to complete
        # task that was not pending"). On a cluster the tasks in flight are cancelled.
        if address is not None:
            for ref in in_flight:
                ray.cancel(ref, force=True)
        raise StudyInterrupted() from None
    tasks_wall_s = time.perf_counter() - t0
    return RunInfo(ray.__version__, address or "local", n_workers, n_nodes, ray_start_s, len(todo), tasks_wall_s)


def _shutdown_quietly() -> None:
    """Stop whatever part of Ray a Ctrl-C during its start left running."""
    try:
        import ray

        ray.shutdown()
    except Exception:  # noqa: BLE001 - nothing more to do on the way out
        pass


def _finish(
    kind: str,
    case: Case,
    k: int,
    result: dict[str, Any],
    shared: Any,
    store: Store,
    pending_parts: dict[str, dict[int, dict[str, Any]]],
    progress: Progress,
    on_case: Callable[[dict[str, Any]], None] | None,
) -> None:
    """Save one finished task; when it completes its case, save the case's row."""
    if kind == "robustness":
        row = {**case.inputs, "case_id": case.case_id, "index": case.index, **result}
        store.save_case(row)
        progress.case_done(row["status"] != "ok")
        progress.task_done()
        if on_case is not None:
            on_case(row)
        return
    parts = pending_parts.get(case.case_id)
    if parts is None:  # the case already failed with an earlier chunk
        progress.task_done()
        return
    parts[k] = result
    if result.get("status") == "failed":
        row = reach_row(case, shared, [], status="failed", error=f"voxels {case.parts[k][1]}..: {result['error']}")
    else:
        store.save_part(case.case_id, k, result)
        if len(parts) < len(case.parts):
            progress.task_done()
            return
        ordered = [parts[i] for i in range(len(case.parts))]
        row = reach_row(case, shared, ordered)
        row["task_s"] = sum(float(p["task_s"]) for p in ordered)
        row["nodes"] = sorted({str(p["node"]) for p in ordered})
    del pending_parts[case.case_id]
    store.save_case(row)
    progress.case_done(row["status"] != "ok")
    progress.task_done()
    if on_case is not None:
        on_case(row)
