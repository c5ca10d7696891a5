"""The workstation's viser page in Chromium, for the browser tests and the benchmarks.

``open_viser_page`` loads the page with ``viser_hook.js``, which remembers the Web Worker that
viser's client keeps its websocket in; ``send`` hands that worker a message as the client does
(``worker.postMessage({type: "send", message})``), so the server sees the same client, handlers
and lease rules as for a mouse action (e.g. ``drag_gizmo``: drag start, update, drag end, on the
page's own gizmo: ``owner`` is its viser client id, ``page_client_id``). Pages opened with the
token (``Workstation.control_url``) may control; others are view only.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from tests.support.wait import wait_until
from workstation.core.types import FloatArray

#: Screenshots of the browser tests.
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
#: The init script that remembers viser's websocket worker as ``window.__viserWorker``.
VISER_HOOK = Path(__file__).with_name("viser_hook.js").read_text(encoding="utf-8")
_A_CANVAS_DRAWN = "() => [...document.querySelectorAll('canvas')].some(c => c.width > 0 && c.height > 0)"


def open_viser_page(
    ctx: Any, url: str, timeout_ms: float = 60_000, init_scripts: Iterable[str] = (), control: bool = True
) -> Any:
    """A new page of ``ctx`` at ``url`` once the 3D canvas and the GUI panel are there (``control``:
    the controls of a page with the token; else the view-only panel's E-STOP), with ``VISER_HOOK``
    (then ``init_scripts``) run before the page's own scripts."""
    page = ctx.new_page()
    page.add_init_script(VISER_HOOK)
    for script in init_scripts:
        page.add_init_script(script)
    page.goto(url)
    # The 3D canvas drawn at a size; not ``wait_for_selector("canvas")``, which may pick the live
    # plot's 0 × 0 canvas when both exist by then (a slow page) and wait on it until it times out.
    page.wait_for_function(_A_CANVAS_DRAWN, timeout=timeout_ms, polling=100)
    page.get_by_role("button", name="Take control" if control else "E-STOP").wait_for(timeout=timeout_ms)
    if not page.evaluate("() => window.__viserWorker !== undefined"):
        raise RuntimeError("viser's websocket worker was not found in the page")
    return page


def send(page: Any, msg: Any) -> None:
    """Send ``msg`` (a ``viser._messages.Message``) as the page's viser client does."""
    page.evaluate("m => window.__viserWorker.postMessage({type: 'send', message: m})", msg.as_serializable_dict())


def page_client_id(page: Any, viewer: Any, timeout_s: float = 20.0) -> int:
    """The viser client id of ``page`` (its session id, ``window.__sdmSession``, looked up in the viewer)."""
    session = page.evaluate("() => window.__sdmSession")
    found: list[int] = []

    def known() -> bool:
        cid = viewer.client_of_session(session)
        if cid is not None:
            found.append(cid)
        return cid is not None

    wait_until(known, timeout_s, "the page's viser client", page)
    return int(found[-1])


def drag_gizmo(page: Any, position_m: FloatArray, owner: int | str = "") -> None:
    """What viser's client sends for a drag of the target gizmo ending at ``position_m`` [m], world:
    of the page's own gizmo if ``owner`` is its client id (``page_client_id``), else of the shared node."""
    from viser import _messages as vm

    own = str(owner)
    send(page, vm.TransformControlsDragStartMessage(name="/target", owner=own))
    x, y, z = (float(v) for v in position_m)
    p = (x, y, z)
    send(page, vm.TransformControlsUpdateMessage(name="/target", wxyz=(1.0, 0.0, 0.0, 0.0), position=p, owner=own))
    send(page, vm.TransformControlsDragEndMessage(name="/target", owner=own))


def click_button(page: Any, name: str) -> None:
    """Click the GUI button labelled exactly ``name``."""
    page.get_by_role("button", name=name, exact=True).click(timeout=60_000, no_wait_after=True)


def take_control_and_enable(page: Any, service: Any) -> str:
    """Take control and enable motion through the page's GUI; returns the holder's id.

    A software-rendered page on a loaded machine may take its time to show the lease's controls:
    a click that came before the box was enabled did nothing, so the box is clicked again while
    the service is not enabled and the page shows it unticked (never a tick of a ticked box)."""
    page.get_by_role("button", name="Take control", exact=True).click(timeout=60_000, no_wait_after=True)
    wait_until(lambda: service.holder is not None, 30, "the lease", page)
    holder = str(service.holder)
    box = page.get_by_role("checkbox").first

    def seen() -> str:
        s = service.snapshot()
        return (
            f"enabled {s.enabled}, estop {s.estop}, holder {s.holder}, stop_reason {s.stop_reason!r}, "
            f"fault {s.fault!r}, box ticked {box.is_checked()}"
        )

    # A click, not ``check()``: the box shows the server's state, which a loaded machine sends back
    # later than Playwright's check looks (it then fails with "did not change its state").
    deadline = time.monotonic() + 40.0
    while not service.snapshot().enabled:
        if not box.is_checked():
            box.click(timeout=30_000, no_wait_after=True)
        with contextlib.suppress(AssertionError):
            wait_until(lambda: service.snapshot().enabled, 5, "motion enabled", page)
        if time.monotonic() > deadline:
            raise AssertionError(f"motion not enabled through the page after 40 s; last seen: {seen()}")
    return holder


@contextlib.contextmanager
def holder_kept_alive(service: Any, every_s: float = 0.1) -> Iterator[None]:
    """Heartbeats for whoever holds control, from this process, while the block runs.

    For browser tests about something else than the deadman: a software-rendered Chromium on a
    loaded 2-CPU machine delivers the page's own beats up to ~0.5 s late now and then, which
    would disable motion mid-test (tests/browser/test_gui_deadman.py tests the page's beats)."""
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(every_s):
            holder = service.holder
            if holder is not None:
                with contextlib.suppress(Exception):  # lost the lease meanwhile
                    service.heartbeat(holder)

    thread = threading.Thread(target=beat, name="test-keep-alive", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def side_target(snap: Any, dist_m: float) -> FloatArray:
    """A point ``dist_m`` [m] beside the snapshot's model tip, across the entry axis (world)."""
    side = np.cross(np.asarray(snap.entry_axis), [0.0, 1.0, 0.0])
    return np.asarray(np.asarray(snap.model_tip_m) + dist_m * side / np.linalg.norm(side), dtype=float)
