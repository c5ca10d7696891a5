"""The workstation's viser page in Chromium, for the browser tests and the benchmarks.

``open_viser_page`` loads the page with ``viser_hook.js``, which remembers the Web Worker that
viser's client keeps its websocket in; ``send`` hands that worker a message as the client does
(``worker.postMessage({type: "send", message})``), so the server sees the same client, handlers
and lease rules as for a mouse action (e.g. ``drag_gizmo``: drag start, update, drag end).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from tests.support.wait import wait_until
from workstation.core.types import FloatArray

#: Screenshots of the browser tests.
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
#: The init script that remembers viser's websocket worker as ``window.__viserWorker``.
VISER_HOOK = Path(__file__).with_name("viser_hook.js").read_text(encoding="utf-8")


def open_viser_page(ctx: Any, url: str, timeout_ms: float = 20_000, init_scripts: Iterable[str] = ()) -> Any:
    """A new page of ``ctx`` at ``url`` once the 3D canvas and the GUI panel are there, with
    ``VISER_HOOK`` (then ``init_scripts``) run before the page's own scripts."""
    page = ctx.new_page()
    page.add_init_script(VISER_HOOK)
    for script in init_scripts:
        page.add_init_script(script)
    page.goto(url)
    page.wait_for_selector("canvas", timeout=timeout_ms)
    page.get_by_role("button", name="Take control").wait_for(timeout=timeout_ms)
    if not page.evaluate("() => window.__viserWorker !== undefined"):
        raise RuntimeError("viser's websocket worker was not found in the page")
    return page


def send(page: Any, msg: Any) -> None:
    """Send ``msg`` (a ``viser._messages.Message``) as the page's viser client does."""
    page.evaluate("m => window.__viserWorker.postMessage({type: 'send', message: m})", msg.as_serializable_dict())


def drag_gizmo(page: Any, position_m: FloatArray) -> None:
    """What viser's client sends for a drag of the target gizmo ending at ``position_m`` [m], world."""
    from viser import _messages as vm

    send(page, vm.TransformControlsDragStartMessage(name="/target"))
    x, y, z = (float(v) for v in position_m)
    p = (x, y, z)
    send(page, vm.TransformControlsUpdateMessage(name="/target", wxyz=(1.0, 0.0, 0.0, 0.0), position=p))
    send(page, vm.TransformControlsDragEndMessage(name="/target"))


def click_button(page: Any, name: str) -> None:
    """Click the GUI button labelled exactly ``name``."""
    page.get_by_role("button", name=name, exact=True).click()


def take_control_and_enable(page: Any, service: Any) -> str:
    """Take control and enable motion through the page's GUI; returns the holder's id."""
    click_button(page, "Take control")
    wait_until(lambda: service.holder is not None, 20, "the lease", page)
    holder = str(service.holder)
    page.get_by_role("checkbox").first.check()
    wait_until(lambda: service.snapshot().enabled, 20, "motion enabled", page)
    return holder


def side_target(snap: Any, dist_m: float) -> FloatArray:
    """A point ``dist_m`` [m] beside the snapshot's model tip, across the entry axis (world)."""
    side = np.cross(np.asarray(snap.entry_axis), [0.0, 1.0, 0.0])
    return np.asarray(np.asarray(snap.model_tip_m) + dist_m * side / np.linalg.norm(side), dtype=float)
