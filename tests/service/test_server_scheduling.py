"""The workstation's own threads (scene, API, recording) at SCHED_RR: who gets it, who must not."""

from __future__ import annotations

import os
import threading

from workstation.app.serve import SERVER_RT_PRIORITY, start_workstation
from workstation.core.realtime import scheduled


def _policy(tid: int) -> int:
    return os.sched_getscheduler(tid)


def _rr_allowed() -> bool:
    probe: list[bool] = []

    def run() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
            probe.append(True)
        except PermissionError:
            probe.append(False)

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return probe[0]


def test_threads_started_inside_get_sched_rr_and_the_caller_gets_its_policy_back() -> None:
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    seen: dict[str, tuple[int, int]] = {}
    go = threading.Event()

    def worker() -> None:
        seen["thread"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        go.wait(5)  # starts its own thread after the block has ended

        def grandchild() -> None:
            seen["grandchild"] = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)

        g = threading.Thread(target=grandchild)
        g.start()
        g.join()

    report: list[str] = []
    with scheduled(os.SCHED_RR, SERVER_RT_PRIORITY, report):
        t = threading.Thread(target=worker)
        t.start()
    go.set()
    t.join(5)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    if _rr_allowed():
        assert report == [f"SCHED_RR {SERVER_RT_PRIORITY}"]
        assert seen["thread"] == (os.SCHED_RR, SERVER_RT_PRIORITY)
        assert seen["grandchild"] == (os.SCHED_RR, SERVER_RT_PRIORITY)
    else:  # not allowed here: said so, and nothing changed
        assert report and report[0].startswith("SCHED_RR refused")
        assert seen["thread"] == before and seen["grandchild"] == before


def test_none_changes_nothing() -> None:
    report: list[str] = []
    seen: list[int] = []
    with scheduled(os.SCHED_RR, None, report):
        t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
        t.start()
        t.join()
    assert report == [] and seen == [os.sched_getscheduler(0)]


def test_workstation_scene_thread_is_rr_and_the_control_process_is_not(tmp_path: object) -> None:
    ws = start_workstation(port=0, rate_hz=125.0, server_rt_priority=SERVER_RT_PRIORITY, recordings_dir=str(tmp_path))
    try:
        scene_tid = ws.viewer._thread.native_id  # type: ignore[attr-defined]
        child = ws.service.pid
        assert child is not None
        child_policies = {int(t): _policy(int(t)) for t in os.listdir(f"/proc/{child}/task")}
        if _rr_allowed():
            assert ws.server_scheduling == f"SCHED_RR {SERVER_RT_PRIORITY}"
            assert _policy(scene_tid) == os.SCHED_RR
            assert os.sched_getparam(scene_tid).sched_priority == SERVER_RT_PRIORITY
            # the loop process was launched before: its threads are FIFO (loop, requests) or normal
            assert os.SCHED_RR not in child_policies.values()
            assert os.SCHED_FIFO in child_policies.values()
        else:
            assert ws.server_scheduling.startswith("SCHED_RR refused")
            assert _policy(scene_tid) == os.SCHED_OTHER
        assert _policy(0) == os.SCHED_OTHER  # the caller's own thread is unchanged
    finally:
        ws.close()
