"""The panel's Enable checkbox follows the loop's ``enabled`` only once the client's own toggle
has been applied: older snapshots must not switch it back (a flicker a browser test once caught)."""

from __future__ import annotations

import dataclasses
import threading
from types import SimpleNamespace

from workstation.scene.viewer import SceneViewer, _ClientPanel
from workstation.service.control_service import ControlService


def test_the_checkbox_waits_for_the_toggle_to_be_applied_then_follows_the_loop() -> None:
    svc = ControlService(rate_hz=500.0)
    svc.tick()
    snap = svc.snapshot()
    enable = SimpleNamespace(value=True)  # the client has just ticked it; the loop is not enabled yet
    panel = _ClientPanel(
        client=SimpleNamespace(client_id=1),
        status=SimpleNamespace(content=""),
        enable=enable,
        readout=SimpleNamespace(content=""),
        plot=None,
        hole=None,
        speed=None,
        eps=None,
        sides=None,
        enable_from_seq=snap.seq + 2,
    )
    viewer = SimpleNamespace(_panels_lock=threading.Lock(), _panels={1: panel}, _history=[], service=svc)

    def refresh(seq: int, enabled: bool) -> None:
        SceneViewer._update_gui(viewer, dataclasses.replace(snap, seq=seq, enabled=enabled), plot=False)  # type: ignore[arg-type]

    refresh(snap.seq + 1, False)  # published before the toggle was applied
    assert enable.value is True
    refresh(snap.seq + 2, True)
    assert enable.value is True
    refresh(snap.seq + 3, False)  # e.g. an e-stop: the loop's word counts again
    assert enable.value is False
