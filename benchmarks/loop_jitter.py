"""Loop jitter with two browsers connected and a target being dragged.

Starts the workstation (control service + viser scene, ``start_workstation``) in a child
process at ``--rate`` Hz, opens ``--clients`` headless Chromium browsers (Debian's
``/usr/bin/chromium`` through Playwright, each its own browser process and profile), lets the
first one take control and enable motion through its GUI, then drags the target gizmo from that
page for ``--seconds``: the page posts the messages viser's client sends for a gizmo drag
(start, then an update every 1/``--drag-hz`` s along a small circle, then end) through its own
websocket worker, as the browser tests do. The circle is slow enough (below the tip speed limit)
that the reference reaches each posted target before the next one, so "the robot responds" has
one meaning: the first loop period whose snapshot carries the new target and a moved reference.

Measured:
- loop periods (``Snapshot.period_s`` of every period, drained from the control process's
  shared-memory ring): error ``|T_k − T|`` median / p99 / max and the
  share of missed periods (``T_k > 1.5 T``: at least one deadline skipped), for the phase in which
  the browsers connect and load the scene, and for the drag window;
- scene updates each client receives: websocket batches (one per server flush) that reach the
  page's main thread and carry scene-node messages, per second (counted in the page by a hook on
  the worker's ``onmessage``); and the scene thread's flushes per second on the server;
- drag latency: the page's send time (``performance.timeOrigin + now()``, wall clock) to the first
  snapshot with that target and a moved reference (``Snapshot.wall_s``), median / p95 /
  max; split into page → server callback and server callback → loop.

The workstation runs in its own process so that Playwright's driver traffic does not share its
GIL; its control loop runs in a process of its own (``ControlProcess``, SCHED_FIFO if allowed).
Where the loop is pinned (``--loop-cpu``, or the idle poller) the browsers run on every CPU but
the loop's, as the README asks of a browser on the workstation's machine
(``--browsers-anywhere`` lets them onto it). Each GUI step (page load, *Take control*, enable)
is timed: one that does not complete within ``--step-timeout`` is a STALLED row of the report
and the window is measured without a drag. The floors: a trivial loop alone, with the idle
poller, and with the poller while every other CPU spins; and the host's steal time for each
(``host_steal``); ``--floors 125,250,500`` prints only those, per rate, without and with the poller.
Run: ``python benchmarks/loop_jitter.py [--seconds 60] [--rate 500] [--clients 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from tests.support import chromium
from tests.support.browser import open_viser_page
from workstation.core import IDLE_POLL_CHOICES, default_loop_cpu, other_cpus, resolve_idle_poll, running_in_vm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import host_steal  # noqa: E402  (benchmarks/host_steal.py)
import stall_trace  # noqa: E402  (benchmarks/stall_trace.py)

#: Scene-node messages (what a scene frame consists of); GUI messages are not counted as scene updates.
_SCENE_TYPES = [
    "SetPositionMessage",
    "SetOrientationMessage",
    "SceneNodeUpdateMessage",
    "SetSceneNodeVisibilityMessage",
    "SetBonePositionMessage",
    "SetBoneOrientationMessage",
]

#: Counts the batches viser's websocket worker hands the page (run after ``tests/support/viser_hook.js``).
_COUNT_BATCHES = """
(() => {
  const SCENE = new Set(SCENE_TYPES);
  window.__batches = [];  // [wall ms, messages, scene-node messages]
  window.__types = {};
  const desc = Object.getOwnPropertyDescriptor(Worker.prototype, "onmessage");
  Object.defineProperty(Worker.prototype, "onmessage", {
    configurable: true,
    enumerable: desc.enumerable,
    get() { return desc.get.call(this); },
    set(fn) {
      if (typeof fn !== "function") { desc.set.call(this, fn); return; }
      desc.set.call(this, function (ev) {
        const d = ev.data;
        if (d && d.type === "message_batch") {
          let s = 0;
          for (const m of d.messages) {
            if (SCENE.has(m.type)) s++;
            window.__types[m.type] = (window.__types[m.type] || 0) + 1;
          }
          window.__batches.push([performance.timeOrigin + performance.now(), d.messages.length, s]);
        }
        return fn.call(this, ev);
      });
    },
  });
})();
""".replace("SCENE_TYPES", json.dumps(_SCENE_TYPES))

#: Drags the target gizmo along a circle from the page (viser's drag messages through its worker).
_START_DRAG = """
([c, u, v, r, periodS, hz, owner]) => {
  // In the page: through the worker, as viser's client sends. In the worker: its own handler.
  const inPage = typeof window !== "undefined";
  const send = inPage
    ? (m) => window.__viserWorker.postMessage({type: "send", message: m})
    : (m) => self.onmessage({data: {type: "send", message: m}});
  self.__sends = [];  // [wall ms, x, y, z]
  self.__owner = owner;  // the page's own gizmo: its viser client id
  send({type: "TransformControlsDragStartMessage", name: "/target", owner});
  const t0 = performance.now();
  self.__dragTimer = setInterval(() => {
    const a = 2 * Math.PI * (performance.now() - t0) / 1000 / periodS;
    const k1 = r * (Math.cos(a) - 1), k2 = r * Math.sin(a);
    const p = [0, 1, 2].map((i) => c[i] + k1 * u[i] + k2 * v[i]);
    send({type: "TransformControlsUpdateMessage", name: "/target", wxyz: [1, 0, 0, 0], position: p, owner});
    self.__sends.push([performance.timeOrigin + performance.now(), p[0], p[1], p[2]]);
  }, 1000 / hz);
}
"""

_STOP_DRAG = """
() => {
  clearInterval(self.__dragTimer);
  const m = {type: "TransformControlsDragEndMessage", name: "/target", owner: self.__owner};
  if (typeof window !== "undefined") window.__viserWorker.postMessage({type: "send", message: m});
  else self.onmessage({data: {type: "send", message: m}});
  return self.__sends;
}
"""


# ------------------------------------------------------------------ the workstation (child) ------
def _child(args: argparse.Namespace) -> None:
    """Run the workstation; stdin lines: ``mark NAME`` (wall time + scene flushes), ``stop``.

    The control loop runs in its own process (``ControlProcess``); a thread here drains every
    period's snapshot from its shared-memory ring (8 s deep at 500 Hz) twice a second.
    """
    import socket

    from workstation.app import start_workstation
    from workstation.app.serve import SERVER_RT_PRIORITY, raise_priority

    priority = raise_priority() if not args.no_nice else "nice 0"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    ws = start_workstation(
        host="127.0.0.1",
        port=port,
        rate_hz=args.rate,
        scene_hz=args.scene_hz,
        fifo_priority=None if args.no_fifo else 40,
        loop_cpu=args.loop_cpu,
        idle_poll=args.idle_poll,
        server_rt_priority=None if args.no_rt else SERVER_RT_PRIORITY,
    )
    svc = ws.service
    if args.no_scene_thread:
        ws.viewer.stop()  # type: ignore[attr-defined]
    snaps: list[Any] = []
    lost = [0]
    stops: list[float] = []  # wall s of each enabled → disabled period (e.g. the deadman)
    done = threading.Event()

    def drain() -> None:
        last = svc.snapshot().seq
        finished = False
        while not finished:
            finished = done.wait(0.5)  # one last drain after ``done``
            cols = svc.columns_since(last, ["wall_s", "period_s", "target_m", "reference_m", "enabled"])
            if len(cols["seq"]):
                lost[0] += int(cols["seq"][0]) - last - 1 + int(np.sum(np.diff(cols["seq"]) - 1))
                on = cols["enabled"].astype(bool)
                stops.extend(
                    float(w) for w, a, b in zip(cols["wall_s"][1:], on[:-1], on[1:], strict=True) if a and not b
                )
                snaps.extend(
                    (float(w), float(p), t.tobytes(), r.tobytes())
                    for w, p, t, r in zip(
                        cols["wall_s"], cols["period_s"], cols["target_m"], cols["reference_m"], strict=True
                    )
                )
                last = int(cols["seq"][-1])

    drainer = threading.Thread(target=drain, daemon=True)
    drainer.start()
    received: list[tuple[float, float, float, float]] = []  # wall s, gizmo position (server callback)

    def on_gizmo(ev: Any) -> None:
        if ev.phase == "update":
            p = ev.target.position
            received.append((time.time(), float(p[0]), float(p[1]), float(p[2])))

    ws.viewer.add_gizmo_listener(on_gizmo)  # type: ignore[attr-defined]
    snap = svc.snapshot()
    print(
        "READY "
        + json.dumps(
            {
                "port": port,
                "url": ws.control_url,
                "tip": snap.model_tip_m.tolist(),
                "axis": snap.entry_axis.tolist(),
                "scheduling": svc.scheduling,
                "priority": f"{ws.server_scheduling}, {priority}",
            }
        ),
        flush=True,
    )
    marks: dict[str, tuple[float, int]] = {}
    for line in sys.stdin:
        cmd = line.split()
        if not cmd:
            continue
        if cmd[0] == "mark":
            marks[cmd[1]] = (time.time(), int(ws.viewer.frames_sent))  # type: ignore[attr-defined]
        elif cmd[0] == "client":  # the viser client id of a page's session (its gizmo's owner)
            print(f"CLIENT {ws.viewer.client_of_session(cmd[1])}", flush=True)  # type: ignore[attr-defined]
        elif cmd[0] == "stop":
            break
    done.set()
    drainer.join(5)
    held = svc.snapshot().held_steps
    ws.close()
    targets: list[tuple[float, float, float, float, bool]] = []  # wall s, target, reference moved
    prev_t, prev_r = b"", b""
    for wall, _, tb, rb in snaps:
        if tb != prev_t:
            t = np.frombuffer(tb)
            targets.append((wall, float(t[0]), float(t[1]), float(t[2]), rb != prev_r))
            prev_t = tb
        prev_r = rb
    out = {
        "period_wall": [w for w, *_ in snaps],
        "periods": [p for _, p, *_ in snaps],
        "lost_records": lost[0],
        "marks": marks,
        "targets": targets,
        "received": received,
        "held_steps": held,
        "motion_stops": stops,
        "scene_frames": list(ws.viewer.frame_log),  # type: ignore[attr-defined]
        "scheduling": svc.scheduling,
        "priority": f"{ws.server_scheduling}, {priority}",
    }
    Path(args.out).write_text(json.dumps(out))
    print("DONE", flush=True)


def _trivial_loop(args: argparse.Namespace) -> None:
    """The machine's own floor: a loop that only sleeps to its deadlines (same schedule and
    SCHED_FIFO priority as the control loop, ~150 µs of work a period), for ``--seconds``."""

    from workstation.core import IdlePoller, default_loop_cpu, pin_to_cpu, try_fifo

    cpu = args.loop_cpu if args.loop_cpu is not None or not args.idle_poll else default_loop_cpu()
    if cpu is not None:
        pin_to_cpu(cpu)
    poller = IdlePoller(cpu) if args.idle_poll and cpu is not None else None
    if poller is not None:
        poller.start()
    try_fifo(40)
    T = 1.0 / args.rate
    periods: list[float] = []
    t0 = time.perf_counter()
    k, last = 0, None
    while time.perf_counter() - t0 < args.seconds:
        now = time.perf_counter()
        if last is not None:
            periods.append(now - last)
        last = now
        x = 0.0
        for i in range(3000):  # ~150 µs, like a controller step
            x += i
        k += 1
        deadline = t0 + k * T
        now = time.perf_counter()
        if now > deadline:
            k = int((now - t0) / T) + 1
            deadline = t0 + k * T
        if deadline - now - 3e-4 > 0:
            time.sleep(deadline - now - 3e-4)
        while time.perf_counter() < deadline:
            pass
    if poller is not None:
        poller.stop()
    Path(args.out).write_text(json.dumps(periods))


def floors_table(args: argparse.Namespace, rates: list[float]) -> None:
    """Where the idle poller starts to pay: the trivial loop's period figures at each rate, as
    ``serve`` would run it without the poller (not pinned) and with it (pinned, poller beside)."""
    secs = args.machine_baseline if args.machine_baseline > 0 else 5.0
    busy = ", the other CPUs spinning" if args.spin_others else ""
    print(
        f"floors: trivial SCHED_FIFO loop (~150 µs of work a period), {secs:g} s each{busy} "
        f"(Python {platform.python_version()}, {os.cpu_count()} CPUs, VM: {running_in_vm()})"
    )
    print(
        f"{'rate Hz':>7} {'idle-poll':>9} {'periods':>8} {'|err| med ms':>12} {'p99 ms':>8} {'max ms':>8} "
        f"{'missed %':>9} {'(n)':>5}  host steal"
    )
    for rate in rates:
        for poll in (False, True):
            a = argparse.Namespace(**{**vars(args), "rate": rate, "machine_baseline": secs, "idle_poll": poll})
            st = _machine_baseline(a, poll, spin_others=args.spin_others)
            print(
                f"{rate:>7g} {'on' if poll else 'off':>9} {st['n']:>8} {st['median']:>12.3f} {st['p99']:>8.3f} "
                f"{st['max']:>8.2f} {st['missed']:>9.3f} {st['n_missed']:>5}  {st['steal']}"
            )


def _pinned_cpu(args: argparse.Namespace) -> int | None:
    """The CPU the control process is pinned to, as ``serve`` pins it (None: not pinned)."""
    if args.loop_cpu is not None:
        return int(args.loop_cpu)
    return default_loop_cpu() if args.idle_poll else None


def _cpu_flags(args: argparse.Namespace, idle_poll: bool | None = None) -> list[str]:
    flags = [] if args.loop_cpu is None else ["--loop-cpu", str(args.loop_cpu)]
    poll = args.idle_poll if idle_poll is None else idle_poll
    return flags + ["--idle-poll", "on" if poll else "off"]


def _machine_baseline(args: argparse.Namespace, idle_poll: bool, spin_others: bool = False) -> dict[str, Any]:
    """The trivial loop's period figures and the host's steal; ``spin_others``: every CPU but the
    loop's kept busy meanwhile (``host_steal.spinners``), as the browsers keep it in the drag window."""
    loop_cpu = args.loop_cpu if args.loop_cpu is not None else default_loop_cpu()
    others = other_cpus(loop_cpu) if spin_others else []
    with tempfile.TemporaryDirectory(prefix="sdm-floor-") as tmp:
        out = Path(tmp) / "floor.json"
        cmd = [sys.executable, __file__, "--trivial", "--rate", str(args.rate)]
        cmd += ["--seconds", str(args.machine_baseline), "--out", str(out)] + _cpu_flags(args, idle_poll)
        with host_steal.spinners(others), host_steal.StealMeter() as steal:
            subprocess.run(cmd, check=True)
        stats = _period_stats(np.asarray(json.loads(out.read_text())), 1.0 / args.rate)
        return stats | {"steal": steal.summary()}


# ------------------------------------------------------------------ the browsers (parent) --------
class _Child:
    def __init__(self, args: argparse.Namespace, out: Path, role: str = "--child") -> None:
        cmd = [sys.executable, __file__, role, "--rate", str(args.rate), "--scene-hz", str(args.scene_hz)]
        cmd += ["--out", str(out)]
        cmd += ["--drag-hz", str(args.drag_hz), "--radius-m", str(args.radius_m), "--circle-s", str(args.circle_s)]
        if args.no_scene_thread:
            cmd.append("--no-scene-thread")
        if args.no_fifo:
            cmd.append("--no-fifo")
        cmd += _cpu_flags(args)
        if args.no_nice:
            cmd.append("--no-nice")
        if args.no_rt:
            cmd.append("--no-rt")
        root = Path(__file__).resolve().parents[1]
        env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        assert self.proc.stdout is not None
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("the workstation process exited before it was ready")
            if line.startswith("READY "):
                self.info: dict[str, Any] = json.loads(line[6:])
                break
            print(line, end="")

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def mark(self, name: str) -> None:
        self.send(f"mark {name}")

    def client_of(self, session: str) -> str:
        """The viser client id of a page's session (``window.__sdmSession``), as the child knows it."""
        self.send(f"client {session}")
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("CLIENT "):
                return line.split()[1]
        raise RuntimeError("the workstation process exited")

    def finish(self) -> None:
        self.send("stop")
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith("DONE"):
                break
        self.proc.wait(20)


def _open_client(pw: Any, url: str, profile: str, timeout_ms: float) -> tuple[Any, Any]:
    ctx = chromium.launch(pw, profile)
    try:
        return ctx, open_viser_page(ctx, url, timeout_ms=timeout_ms, init_scripts=(_COUNT_BATCHES,))
    except BaseException:
        ctx.close()
        raise


def _ws_worker(page: Any) -> Any:
    """The page's viser websocket worker (Playwright runs scripts in it)."""
    for w in page.workers:  # a blob: URL; viser's websocket worker handles "send" in self.onmessage
        if w.evaluate("() => typeof self.onmessage === 'function' && typeof self.WebSocket === 'function'"):
            return w
    raise RuntimeError(f"no websocket worker among {[w.url for w in page.workers]}")


def _run(args: argparse.Namespace) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="sdm-jitter-") as tmp:
        out = Path(tmp) / "child.json"
        child = _Child(args, out)
        url = child.info["url"]  # with the token: the pages may take control
        pages: list[Any] = []
        ctxs: list[Any] = []
        wall: dict[str, float] = {}
        steps = _Steps()
        holder_ok = False
        if not args.browsers_anywhere:  # Playwright's driver and the browsers inherit this affinity
            loop_cpu = _pinned_cpu(args)
            assert loop_cpu is not None
            os.sched_setaffinity(0, set(other_cpus(loop_cpu)) or {loop_cpu})
        try:
            with sync_playwright() as pw:
                time.sleep(args.baseline)
                child.mark("idle_end")
                child.mark("connect_start")
                timeout_ms = args.step_timeout * 1e3
                for i in range(args.clients):
                    opened = steps.run(
                        f"open the page (client {i})",
                        lambda i=i: _open_client(pw, url, str(Path(tmp) / f"profile-{i}"), timeout_ms),
                    )
                    if opened is not None:
                        ctxs.append(opened[0])
                        pages.append(opened[1])
                if pages:
                    a = pages[0]
                    held = steps.run(
                        "click Take control",
                        lambda: a.get_by_role("button", name="Take control", exact=True).click(timeout=timeout_ms),
                    )
                    if held is not None and not args.no_scene_thread:  # the scene thread shows the holder
                        held = steps.run(
                            "  … the page shows you as holder",
                            lambda: a.get_by_text(re.compile(r"you \(client \d+\)")).first.wait_for(timeout=timeout_ms),
                        )
                    elif held is not None:
                        time.sleep(2.0)
                    if held is not None:
                        held = steps.run(
                            "tick Enable motion", lambda: a.get_by_role("checkbox").first.check(timeout=timeout_ms)
                        )
                    if held is not None and not args.no_scene_thread:
                        held = steps.run(
                            "  … the page shows mode idle",
                            lambda: a.get_by_role("cell", name="idle", exact=True).wait_for(timeout=timeout_ms),
                        )
                    holder_ok = held is not None
                time.sleep(args.settle)
                child.mark("connect_end")
                tip = np.asarray(child.info["tip"])
                axis = np.asarray(child.info["axis"])
                u = np.cross(axis, [0.0, 1.0, 0.0])
                u /= np.linalg.norm(u)
                v = np.cross(axis, u)
                for p in pages:
                    p.evaluate("() => { window.__batches = []; }")
                child.mark("measure_start")
                wall["measure_start"] = time.time() * 1e3
                dragger: Any = None
                if pages and holder_ok:  # a stalled page: the window is measured without a drag
                    owner = child.client_of(pages[0].evaluate("() => window.__sdmSession"))
                    dragger = pages[0] if args.drag_from == "page" else _ws_worker(pages[0])
                    dragger.evaluate(
                        _START_DRAG,
                        [tip.tolist(), u.tolist(), v.tolist(), args.radius_m, args.circle_s, args.drag_hz, owner],
                    )
                t_end = time.monotonic() + args.seconds
                with host_steal.StealMeter() as steal:
                    while time.monotonic() < t_end:
                        wait_s = min(1.0, t_end - time.monotonic())
                        if pages and holder_ok:
                            pages[0].wait_for_timeout(wait_s * 1e3)
                        else:
                            time.sleep(max(0.0, wait_s))
                child.mark("measure_end")
                wall["measure_end"] = time.time() * 1e3
                sends = dragger.evaluate(_STOP_DRAG) if dragger is not None else []
                batches = [steps.quietly(lambda p=p: p.evaluate("() => window.__batches"), []) for p in pages]
                types = [steps.quietly(lambda p=p: p.evaluate("() => window.__types"), {}) for p in pages]
                for ctx in ctxs:
                    steps.quietly(ctx.close, None)
        finally:
            child.finish()
        data = json.loads(out.read_text())
    data.update(sends=sends, batches=batches, types=types, wall=wall, steal=steal.summary(), steps=steps.rows)
    return data


class _Steps:
    """The GUI steps of the run, timed; a step that does not complete within its timeout (a
    stalled page) is a row of the report, not a traceback, and the steps after it are skipped."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, str]] = []  # step, seconds, "ok" / what went wrong

    def run(self, name: str, fn: Any) -> Any:
        """``fn()``'s result (``True`` for None), or None if it failed or timed out."""
        t0 = time.monotonic()
        try:
            out = fn()
        except Exception as exc:  # noqa: BLE001 - Playwright's TimeoutError and Error: a figure
            dt = time.monotonic() - t0
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            what = "STALLED" if "timeout" in type(exc).__name__.lower() or "Timeout" in first else "FAILED"
            self.rows.append((name, dt, f"{what}: {first[:90]}"))
            return None
        self.rows.append((name, time.monotonic() - t0, "ok"))
        return True if out is None else out

    @staticmethod
    def quietly(fn: Any, default: Any) -> Any:
        try:
            return fn()
        except Exception:  # noqa: BLE001 - a page that stalled may not answer any more
            return default


# ------------------------------------------------------------------ figures ----------------------
def _period_stats(periods: np.ndarray, T: float) -> dict[str, float]:
    if len(periods) == 0:
        return {"n": 0, "median": float("nan"), "p99": float("nan"), "max": float("nan"), "missed": float("nan")}
    err = np.abs(periods - T)
    return {
        "n": len(periods),
        "median": float(np.median(err)) * 1e3,
        "p99": float(np.percentile(err, 99)) * 1e3,
        "max": float(err.max()) * 1e3,
        "max_period": float(periods.max()) * 1e3,
        "missed": float(np.mean(periods > 1.5 * T)) * 100,
        "n_missed": int(np.sum(periods > 1.5 * T)),
    }


def _first_match(t_from: float, p: np.ndarray, ev: np.ndarray, tol: float = 1e-7) -> float | None:
    """Time of the first event in ``ev`` (rows: t, x, y, z) at position ``p`` within [t_from − 0.05 s, t_from + 2 s]."""
    if len(ev) == 0:
        return None
    near = (ev[:, 0] >= t_from - 0.05) & (ev[:, 0] <= t_from + 2.0)
    hit = np.flatnonzero(near & (np.linalg.norm(ev[:, 1:4] - p, axis=1) < tol))
    return None if len(hit) == 0 else float(ev[hit[0], 0])


def analyse(d: dict[str, Any], rate_hz: float) -> dict[str, Any]:
    T = 1.0 / rate_hz
    periods = np.asarray(d["periods"])
    ends = np.asarray(d["period_wall"])  # wall time at the start of the period that ended the interval
    m = d["marks"]
    phases = {
        "before clients (scene thread only)": (ends[0] + 1.0, m["idle_end"][0]),
        "clients connecting + taking control": (m["connect_start"][0], m["connect_end"][0]),
        "drag window (all clients connected)": (m["measure_start"][0], m["measure_end"][0]),
    }
    loop = {}
    for name, (a, b) in phases.items():
        sel = (ends > a) & (ends <= b)
        loop[name] = _period_stats(periods[sel], T) | {"seconds": b - a}
    # the worst stalls of the drag window, with when they happened
    a, b = phases["drag window (all clients connected)"]
    sel = np.flatnonzero((ends > a) & (ends <= b))
    worst = sel[np.argsort(periods[sel])[-5:][::-1]] if len(sel) else sel
    stalls = [(float(ends[i] - a), float(periods[i]) * 1e3) for i in worst]
    # scene updates per client
    w0, w1 = d["wall"]["measure_start"], d["wall"]["measure_end"]
    clients = []
    for bl in d["batches"]:
        b = np.asarray(bl, dtype=float).reshape(-1, 3)
        b = b[(b[:, 0] >= w0) & (b[:, 0] < w1)]
        scene = b[b[:, 2] > 0]
        secs = (w1 - w0) / 1e3
        bins = np.histogram(scene[:, 0], bins=np.arange(w0, w1 + 1, 1000.0))[0] if len(scene) else np.zeros(1)
        gaps = np.diff(scene[:, 0]) if len(scene) > 1 else np.zeros(1)
        clients.append(
            {
                "batches_s": len(b) / secs,
                "scene_s": len(scene) / secs,
                "scene_s_min_1s": float(bins[:-1].min()) if len(bins) > 1 else float(bins.min()),
                "gap_p99_ms": float(np.percentile(gaps, 99)),
                "gap_max_ms": float(gaps.max()),
            }
        )
    (t_ms, f_ms), (t_me, f_me) = m["measure_start"], m["measure_end"]
    server_fps = (f_me - f_ms) / (t_me - t_ms)
    fr = np.asarray(d.get("scene_frames", []), dtype=float).reshape(-1, 3)
    fr = fr[(fr[:, 0] >= t_ms) & (fr[:, 0] <= t_me)]
    scene_thread = {
        "frames": len(fr),
        "late_med_ms": float(np.median(fr[:, 1]) * 1e3) if len(fr) else 0.0,
        "late_p95_ms": float(np.percentile(fr[:, 1], 95) * 1e3) if len(fr) else 0.0,
        "work_med_ms": float(np.median(fr[:, 2]) * 1e3) if len(fr) else 0.0,
        "work_p95_ms": float(np.percentile(fr[:, 2], 95) * 1e3) if len(fr) else 0.0,
    }
    # drag latency
    sends = np.asarray(d["sends"], dtype=float).reshape(-1, 4)
    tg = np.asarray(d["targets"], dtype=float).reshape(-1, 5)
    rc = np.asarray(d["received"], dtype=float).reshape(-1, 4)
    moved_ev = tg[tg[:, 4] > 0]
    lat, recv, loop_lat = [], [], []
    superseded = 0
    for row in sends:
        t_send = row[0] / 1e3
        p = row[1:4]
        t_m = _first_match(t_send, p, moved_ev)
        t_r = _first_match(t_send, p, rc)
        if t_m is None:
            superseded += 1
            continue
        lat.append(t_m - t_send)
        if t_r is not None:
            recv.append(t_r - t_send)
            loop_lat.append(t_m - t_r)
    drag_s = (w1 - w0) / 1e3
    return {
        "loop": loop,
        "stalls": stalls,
        "clients": clients,
        "server_fps": server_fps,
        "scene_thread": scene_thread,
        "drag": {
            "sends": len(sends),
            "send_rate": len(sends) / drag_s if drag_s > 0 else 0.0,
            "matched": len(lat),
            "superseded": superseded,
            "total": np.asarray(lat) * 1e3,
            "to_server": np.asarray(recv) * 1e3,
            "server_to_loop": np.asarray(loop_lat) * 1e3,
        },
        "held_steps": d["held_steps"],
        "motion_stops": [
            w - m["measure_start"][0] for w in d["motion_stops"] if m["measure_start"][0] <= w <= m["measure_end"][0]
        ],
        "scheduling": d["scheduling"],
        "priority": d["priority"],
        "lost_records": d["lost_records"],
        "types": d["types"],
    }


def _q(a: np.ndarray, p: float) -> str:
    return f"{np.percentile(a, p):8.2f}" if len(a) else "     n/a"


def report_steps(rows: list[tuple[str, float, str]]) -> None:
    """The GUI steps: how long each took, and which stalled (a figure, not a traceback)."""
    print(f"\n{'GUI step (Chromium, the first client)':<38} {'s':>6}  result")
    for name, dt, result in rows:
        print(f"{name:<38} {dt:>6.1f}  {result}")
    stalled = [name for name, _, result in rows if result != "ok"]
    if stalled:
        names = ", ".join(s.strip() for s in stalled)
        print(f"the page did not complete: {names}; the window below ran without a drag")


def report(r: dict[str, Any], args: argparse.Namespace) -> None:
    extra = ", scene thread OFF" if args.no_scene_thread else ""
    print(
        f"\nloop jitter: {args.rate:g} Hz loop (T = {1e3 / args.rate:.3f} ms) in its own process "
        f"({r['scheduling']}), scene {args.scene_hz:g} Hz (workstation {r['priority']}), "
        f"{args.clients} Chromium client(s) {'on any CPU' if args.browsers_anywhere else 'off the loop CPU'}"
        f"{'' if _pinned_cpu(args) is not None else ' (the loop is not pinned)'}, "
        f"drag {args.drag_hz:g} Hz for {args.seconds:g} s "
        f"(Python {platform.python_version()}, {os.cpu_count()} CPUs{extra}); "
        f"periods not drained from the ring: {r['lost_records']}"
    )
    report_steps(r.get("steps", []))
    print(
        f"\n{'phase':<38} {'s':>5} {'periods':>8} {'|err| med ms':>12} {'p99 ms':>8} {'max ms':>8} "
        f"{'max T ms':>9} {'missed %':>9} {'(n)':>6}"
    )
    for name, s in r["loop"].items():
        if s["n"] == 0:
            print(f"{name:<38} {s['seconds']:>5.1f} {0:>8}")
            continue
        print(
            f"{name:<38} {s['seconds']:>5.1f} {s['n']:>8} {s['median']:>12.3f} {s['p99']:>8.3f} {s['max']:>8.2f} "
            f"{s['max_period']:>9.2f} {s['missed']:>9.3f} {s['n_missed']:>6}"
        )
    print("host steal (the vCPU runnable on the host but not run; /proc/stat):")
    for name, s in r["loop"].items():
        if "steal" in s:
            print(f"  {name:<38} {s['steal']}")
    print(
        "worst periods in the drag window (t into window s, period ms): "
        + ", ".join(f"{t:.1f}: {p:.1f}" for t, p in r["stalls"])
    )
    print(
        f"\n{'scene updates (drag window)':<38} {'batches/s':>10} {'scene/s':>8} {'min 1-s':>8} "
        f"{'gap p99 ms':>11} {'gap max ms':>11}"
    )
    for i, c in enumerate(r["clients"]):
        role = "holder" if i == 0 else "viewer"
        print(
            f"{'client ' + str(i) + ' (' + role + ')':<38} {c['batches_s']:>10.1f} {c['scene_s']:>8.1f} "
            f"{c['scene_s_min_1s']:>8.0f} {c['gap_p99_ms']:>11.1f} {c['gap_max_ms']:>11.1f}"
        )
    print(f"{'server scene flushes':<38} {r['server_fps']:>10.1f}")
    st = r["scene_thread"]
    print(
        f"scene thread: {st['frames']} frames; wake-up late median {st['late_med_ms']:.2f} ms, "
        f"p95 {st['late_p95_ms']:.2f} ms; frame work median {st['work_med_ms']:.2f} ms, p95 {st['work_p95_ms']:.2f} ms"
    )
    d = r["drag"]
    print(
        f"\ndrag latency: {d['sends']} gizmo updates sent ({d['send_rate']:.1f}/s), {d['matched']} matched to a "
        f"moving reference, {d['superseded']} superseded/unmatched; held steps {r['held_steps']}; "
        f"motion stopped (e.g. the deadman: the holder page's heartbeats late) {len(r['motion_stops'])} times"
        + (f" at {', '.join(f'{t:.1f}' for t in r['motion_stops'][:5])} s" if r["motion_stops"] else "")
    )
    print(f"{'latency ms':<38} {'median':>8} {'p95':>8} {'max':>8}")
    for name, key in [
        ("page send → reference moving", "total"),
        ("  page send → server callback", "to_server"),
        ("  server callback → reference moving", "server_to_loop"),
    ]:
        a = d[key]
        mx = f"{a.max():8.2f}" if len(a) else "     n/a"
        print(f"{name:<38} {_q(a, 50)} {_q(a, 95)} {mx}")
    if args.verbose:
        print("message types seen by the clients:", r["types"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the drag window [s]")
    ap.add_argument("--rate", type=float, default=500.0, help="control loop rate [Hz]")
    ap.add_argument("--scene-hz", type=float, default=40.0, help="scene update rate [Hz] (serve's default 40)")
    ap.add_argument("--clients", type=int, default=2, help="Chromium clients (the first one drags)")
    ap.add_argument("--drag-hz", type=float, default=30.0, help="gizmo updates per second")
    ap.add_argument(
        "--drag-from",
        choices=["worker", "page"],
        default="worker",
        help="post the drag from the websocket worker (default) or the page's main thread (starved by rendering)",
    )
    ap.add_argument("--baseline", type=float, default=5.0, help="seconds measured before the browsers start")
    ap.add_argument("--radius-m", type=float, default=0.002, help="radius of the dragged circle [m]")
    ap.add_argument("--circle-s", type=float, default=4.0, help="time per circle [s]")
    ap.add_argument("--settle", type=float, default=2.0, help="wait after connecting before measuring [s]")
    ap.add_argument("--no-nice", action="store_true", help="experiment: the workstation at nice 0 (serve asks -10)")
    ap.add_argument("--no-fifo", action="store_true", help="experiment: normal scheduling for the loop (no SCHED_FIFO)")
    ap.add_argument(
        "--no-rt", action="store_true", help="experiment: the scene's threads at normal scheduling (serve: SCHED_RR)"
    )
    ap.add_argument("--no-scene-thread", action="store_true", help="experiment: stop the scene update thread")
    ap.add_argument("--json", type=str, default="", help="also write the raw measurements here")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument(
        "--machine-baseline",
        type=float,
        default=20.0,
        help="seconds of a trivial SCHED_FIFO loop first, alone: the machine's own floor (0 = skip)",
    )
    ap.add_argument("--loop-cpu", type=int, default=None, help="pin the control process to this CPU")
    ap.add_argument(
        "--idle-poll",
        choices=IDLE_POLL_CHOICES,
        default="auto",
        help="keep the loop's CPU from idling, as serve does (a SCHED_IDLE poller on the loop's CPU; "
        "default auto: on inside a VM)",
    )
    ap.add_argument(
        "--trace",
        default="",
        metavar="FILE",
        help="record the kernel's scheduler trace on the loop's CPU into FILE (root) and say why each missed "
        "period of the drag window was missed",
    )
    ap.add_argument(
        "--browsers-anywhere",
        action="store_true",
        help="experiment: let the browsers run on the loop's CPU too (default: every CPU but the loop's, as "
        "the README asks of a browser on the workstation's machine)",
    )
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--trivial", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=str, default="", help=argparse.SUPPRESS)
    ap.add_argument(
        "--step-timeout",
        type=float,
        default=30.0,
        help="how long a GUI step (page load, a click) may take before it counts as stalled [s]",
    )
    ap.add_argument(
        "--floors",
        default="",
        metavar="RATES",
        help="only the trivial loop's floors at these rates [Hz] (e.g. 125,250,500), without and with the idle "
        "poller, --machine-baseline s each (--spin-others: the other CPUs kept busy meanwhile); then exit",
    )
    ap.add_argument("--spin-others", action="store_true", help="with --floors: keep every other CPU busy")
    args = ap.parse_args()
    if args.floors:
        floors_table(args, [float(r) for r in args.floors.split(",")])
        return
    args.idle_poll = resolve_idle_poll(args.idle_poll, args.rate)  # the same choice as ``serve``
    if _pinned_cpu(args) is None:  # a loop not pinned has no CPU of its own to keep the browsers off
        args.browsers_anywhere = True
    if args.child:
        _child(args)
        return
    if args.trivial:
        _trivial_loop(args)
        return
    floors: dict[str, dict[str, float]] = {}
    if args.machine_baseline > 0:  # the machine's floor as configured, and (idle-poll on) without the poller
        for poll in [False, True] if args.idle_poll else [False]:
            name = f"floor: trivial loop{', idle-poll' if poll else ' alone'}"
            floors[name] = _machine_baseline(args, poll) | {"seconds": args.machine_baseline}
        if len(os.sched_getaffinity(0)) > 1:  # what the host takes once every vCPU is busy, as with browsers
            name = f"floor:{' idle-poll,' if args.idle_poll else ''} other CPUs spinning"
            floors[name] = _machine_baseline(args, args.idle_poll, spin_others=True) | {
                "seconds": args.machine_baseline
            }
    if args.trace:
        why = stall_trace.available()
        if why is not None:
            print(f"error: --trace: {why}", file=sys.stderr)
            raise SystemExit(2)
        cpus = [args.loop_cpu if args.loop_cpu is not None else default_loop_cpu()] if args.idle_poll else []
        with stall_trace.kernel_trace(cpus or sorted(os.sched_getaffinity(0)), Path(args.trace)):
            data = _run(args)
    else:
        data = _run(args)
    if args.json:
        Path(args.json).write_text(json.dumps(data))
    r = analyse(data, args.rate)
    r["steps"] = data["steps"]
    r["loop"]["drag window (all clients connected)"]["steal"] = data["steal"]
    r["loop"] = floors | r["loop"]
    report(r, args)
    if args.trace:
        _report_trace(data, args)


def _report_trace(data: dict[str, Any], args: argparse.Namespace) -> None:
    """The drag window's missed periods, sorted by what the kernel trace shows (``stall_trace``)."""
    off = time.time() - time.monotonic()  # snapshots carry wall time, the trace the monotonic clock
    t0, t1 = data["marks"]["measure_start"][0], data["marks"]["measure_end"][0]
    rows = [(w - off, p) for w, p in zip(data["period_wall"], data["periods"], strict=True) if t0 <= w <= t1]
    a = stall_trace.attribute(Path(args.trace), [w for w, _ in rows], [p for _, p in rows], 1.0 / args.rate)
    held = ", ".join(f"{n} {c}" for n, c in a.held_by.most_common(4))
    print(
        f"\nkernel trace ({args.trace}): {a.missed} missed periods in the drag window: "
        f"{a.silent} with the loop's CPU silent > 2.5 ms (no timer tick or interrupt delivered: the vCPU not "
        f"running), {a.held} woken on time but another task kept the CPU > 1 ms ({held or '-'}), {a.other} other; "
        f"longest silence {a.longest_silence_s * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    threading.current_thread().name = "loop-jitter"
    main()
