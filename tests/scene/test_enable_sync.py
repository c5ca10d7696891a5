"""The panel's Enable checkbox follows the loop's ``enabled`` only once the client's own toggle
has been applied: older snapshots must not switch it back (no flicker after a click)."""

from __future__ import annotations

import contextlib
import dataclasses
from types import SimpleNamespace
from typing import Any

from workstation.scene.panel import ClientPanel
from workstation.service.control_service import ControlService


class _Handle(SimpleNamespace):
    """A GUI element that keeps its value and ignores its callbacks."""

    def on_click(self, fn: Any) -> Any:
        return fn

    on_update = on_click


class _Gui:
    """The parts of ``viser.ClientHandle.gui`` the panel builds with, without a browser."""

    def add_markdown(self, content: str, **_: Any) -> _Handle:
        return _Handle(content=content)

    def add_button(self, label: str, **_: Any) -> _Handle:
        return _Handle(value=False, disabled=False)

    def add_checkbox(self, label: str, initial_value: bool, **_: Any) -> _Handle:
        return _Handle(value=initial_value)

    def add_dropdown(self, label: str, options: list[str], initial_value: str, **_: Any) -> _Handle:
        return _Handle(value=initial_value)

    def add_slider(self, label: str, lo: float, hi: float, step: float, initial_value: float, **_: Any) -> _Handle:
        return _Handle(value=initial_value)

    def add_uplot(self, data: Any, series: Any, **_: Any) -> _Handle:
        return _Handle(data=data)

    def add_folder(self, label: str, **_: Any) -> contextlib.nullcontext[None]:
        return contextlib.nullcontext()


def test_the_checkbox_waits_for_the_toggle_to_be_applied_then_follows_the_loop() -> None:
    svc = ControlService(rate_hz=500.0)
    svc.tick()
    snap = svc.snapshot()
    panel = ClientPanel(SimpleNamespace(client_id=1, gui=_Gui()), svc, authorized=True)  # type: ignore[arg-type]
    enable = panel.enable
    enable.value = True  # the client has just ticked it; the loop is not enabled yet
    panel.enable_from_seq = snap.seq + 2

    def refresh(seq: int, enabled: bool) -> None:
        panel.update(dataclasses.replace(snap, seq=seq, enabled=enabled), None)

    refresh(snap.seq + 1, False)  # published before the toggle was applied
    assert enable.value is True
    refresh(snap.seq + 2, True)
    assert enable.value is True
    refresh(snap.seq + 3, False)  # e.g. an e-stop: the loop's word counts again
    assert enable.value is False
