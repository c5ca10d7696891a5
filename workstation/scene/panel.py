"""One browser's GUI panel: control lease, enable, e-stop, entry hole, controller settings, lesion path,
recording, and the status, readout and live plot refreshed from snapshots.

A view-only client (no token) gets the status, the readout, the plot and the E-STOP, nothing else:
the other controls are not even built for it, and its requests are refused here too. The
callbacks run on viser's threads and only post requests to the service, in the client's name
(``client.client_name``); a refusal is shown to that client.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import viser
import viser.uplot

from workstation.core import FloatArray, LesionPath, Snapshot
from workstation.core import anatomy as anat
from workstation.scene.client import VIEW_ONLY_TEXT, client_name, holder_or_tell, post, view_only_notice
from workstation.scene.coverage_view import coverage_readout
from workstation.service import ControlPort

#: ``enable_from_seq`` while the client's own toggle is being posted: no snapshot overrides it.
_IN_FLIGHT = 2**62


def record_status(active: Any) -> str:
    """The *Recording* folder's status line for the running recording ``active`` (a
    ``RecordingInfo``; None: not recording): REC with its time and size, or FAILED with the reason."""
    if active is None:
        return "not recording"
    m, s = divmod(active.duration_s, 60.0)
    size = f"{active.mcap_bytes / 1e6:.1f} MB telemetry" + (
        f" + {active.viser_bytes / 1e6:.1f} MB scene" if active.viser_bytes else ""
    )
    if active.state == "failed":
        when = f"{active.id} · {int(m):02d}:{s:04.1f}"
        return f"❌ **FAILED** {when} · {active.error} — *Stop recording* to keep what was written"
    text = f"🔴 **REC** {active.id} · {int(m):02d}:{s:04.1f} · {size}"
    return text + (f"  \n⚠️ {active.error}" if active.error else "")


def wall_readout(snap: Snapshot) -> str:
    """The readout's rows of the tip's distance to the lesion wall and the fixtures (a table's cells)."""
    d = snap.tip_outside_lesion_m
    where = "OUTSIDE" if d > 5e-6 else "inside"
    text = f"tip to lesion wall | **{abs(d) * 1e3:.2f} mm** {where}"
    if snap.fixtures:
        bound = f", holding: {snap.fixture_binding}" if snap.fixture_binding else ""
        text += f" |\n| fixtures | {snap.fixtures} (wall {snap.wall_clearance_m * 1e3:.2f} mm{bound})"
    return text


def _hole_name(anatomy: anat.Anatomy, point_m: tuple[float, float, float]) -> str:
    """The name of the screw hole centered nearest to ``point_m``."""
    holes = anatomy.holes()
    d = [float(np.linalg.norm(np.asarray(h.point_m) - np.asarray(point_m))) for h in holes]
    return holes[int(np.argmin(d))].name


class ClientPanel:
    """The GUI of one browser ``client``, built on construction.

    Args:
        client: the viser client.
        service: the control service (read through snapshots, commanded through its API).
        authorized: the client carried the token (False: view only: status, readout, plot, E-STOP).
        lesion_path: the planned path the "Run lesion path" button runs (None: none).
        recordings: a ``workstation.recording.manager.RecordingManager`` for the record / stop
            controls (None: no controls).
        coverage: the lesion's coverage (``service.CoverageTracker``) for the readout (None: no row).
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        service: ControlPort,
        authorized: bool,
        lesion_path: LesionPath | None = None,
        recordings: Any = None,
        coverage: Any = None,
    ) -> None:
        self.client = client
        self.coverage = coverage
        self.service = service
        self.authorized = authorized
        self.lesion_path = lesion_path
        self.recordings = recordings
        #: The values last sent per GUI element (unchanged ones are not re-sent).
        self.last: dict[str, Any] = {}
        #: The checkbox follows ``Snapshot.enabled`` only from this snapshot on: the ones published
        #: before the client's own toggle was applied would switch it back.
        self.enable_from_seq = 0
        #: (record button, stop button, status markdown) when recordings are attached.
        self.record: tuple[Any, Any, Any] | None = None
        svc = service
        gui = client.gui
        self.status = gui.add_markdown("**Control:** …")
        if not authorized:
            estop = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP)
            estop.on_click(self._on_estop)  # open to every viewer, like a physical button
            self._add_readout(gui)
            return
        st = svc.settings
        take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
        release = gui.add_button("Release control")
        self.enable: Any = gui.add_checkbox(
            "Enable motion", False, hint="Deadman-style: nothing moves until this is on"
        )
        estop = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP)
        reset = gui.add_button("Reset e-stop")
        with gui.add_folder("Entry"):
            self._hole_names = [h.name for h in svc.holes]
            self.hole = gui.add_dropdown(
                "Screw hole", self._hole_names, initial_value=self._hole_names[svc.snapshot().hole_index]
            )
            redock = gui.add_button("Re-dock")
        with gui.add_folder("Controller"):
            self.speed = gui.add_slider("Tip speed (mm/s)", 1.0, 50.0, 0.5, st.tip_speed_max_m_s * 1e3)
            self.eps = gui.add_slider("ε (mm)", 0.2, 3.0, 0.05, st.eps_m * 1e3)
            self.sides = gui.add_slider("Polygon sides", 4, 32, 1, st.polygon_sides)
        with gui.add_folder("Path"):
            run = gui.add_button("Run lesion path")
            stop = gui.add_button("Stop path")
        self._add_readout(gui)
        take.on_click(partial(self._request, svc.take_control))
        release.on_click(partial(self._request, svc.release_control))
        estop.on_click(self._on_estop)  # open to every client
        reset.on_click(partial(self._request, svc.reset_estop))
        self.enable.on_update(self._on_enable)
        redock.on_click(self._on_redock)
        self.speed.on_update(partial(self._on_setting, "tip_speed_max_m_s", self.speed, 1e-3, float))
        self.eps.on_update(partial(self._on_setting, "eps_m", self.eps, 1e-3, float))
        self.sides.on_update(partial(self._on_setting, "polygon_sides", self.sides, 1.0, int))
        run.on_click(self._on_run_path)
        stop.on_click(partial(self._request, svc.stop_path))
        if recordings is not None:
            self.record = self._add_record_controls()

    def _add_readout(self, gui: Any) -> None:
        self.readout = gui.add_markdown("")
        t0 = np.zeros(1)
        self.plot = gui.add_uplot(
            (t0, t0, t0),
            (
                viser.uplot.Series(label="t (s)"),
                viser.uplot.Series(label="tip error (mm)", stroke="#1f77b4", width=2),
                viser.uplot.Series(label="RCM distance (mm)", stroke="#d62728", width=2),
            ),
            title="Tip error and RCM distance",
            aspect=1.6,
        )

    # ---------------------------------------------------------------- callbacks ---------------
    def _post(self, fn: Callable[[str], object]) -> bool:
        """Post a request of this client; a view-only client's is refused here (and never built)."""
        if not self.authorized:
            view_only_notice(self.client)
            return False
        return post(self.client, fn)

    def _on_estop(self, _: Any) -> None:
        post(self.client, self.service.estop)

    def _request(self, fn: Callable[[str], object], _: Any) -> None:
        """A button's click: post ``fn(client id)``."""
        self._post(fn)

    def _on_enable(self, ev: Any) -> None:
        if ev.client_id is None:  # our own refresh of the checkbox
            return
        svc = self.service
        self.enable_from_seq = _IN_FLIGHT  # the scene thread leaves the checkbox alone meanwhile
        ok = self._post(svc.enable if self.enable.value else svc.disable)
        if not ok:
            self.enable_from_seq = 0
            self.enable.value = svc.snapshot().enabled
        else:  # applied at the loop's next period: the one in progress may not have seen it
            self.enable_from_seq = svc.snapshot().seq + 2

    def _on_setting(self, name: str, handle: Any, scale: float, cast: Callable[[Any], Any], ev: Any) -> None:
        """A slider moved by the client: ``settings.name = cast(value · scale)``."""
        if ev.client_id is None:
            return
        self._post(lambda c: self.service.update_settings(c, **{name: cast(handle.value * scale)}))

    def _on_redock(self, _: Any) -> None:
        idx = self._hole_names.index(self.hole.value)
        if not self.authorized or not holder_or_tell(self.service, self.client, self.client.client_id):
            return
        if self.service.snapshot().enabled:
            self._confirm_redock(idx)
        else:
            self._redock(idx)

    def _confirm_redock(self, idx: int) -> None:
        gui = self.client.gui
        with gui.add_modal("Re-dock while enabled?") as modal:
            gui.add_markdown("Motion is enabled. Disable motion and re-dock into the chosen hole?")
            yes = gui.add_button("Disable and re-dock", color="red")
            no = gui.add_button("Cancel")
            yes.on_click(partial(self._on_disable_and_redock, modal, idx))
            no.on_click(lambda _: modal.close())

    def _on_disable_and_redock(self, modal: Any, idx: int, _: Any) -> None:
        modal.close()
        if self._post(self.service.disable):
            self._redock(idx)

    def _redock(self, idx: int) -> None:
        note = self.client.add_notification("Re-docking", f"Docking into {self.service.holes[idx].name}…", loading=True)
        if self._post(lambda c: self.service.redock(c, idx)) and self.coverage is not None:
            self.coverage.reset(after_seq=self.service.snapshot().seq + 1)  # coverage restarts after a re-dock
        note.remove()

    def _on_run_path(self, _: Any) -> None:
        svc = self.service
        snap = svc.snapshot()
        plan = self.lesion_path
        if plan is None:
            self.client.add_notification("No lesion path", "No lesion path is planned.", color="red")
            return
        if float(np.linalg.norm(np.asarray(snap.rcm_m) - np.asarray(plan.entry_point_m))) > 1e-4:
            hole = _hole_name(svc.anatomy, plan.entry_point_m)
            self.client.add_notification(
                "Wrong entry", f"The lesion path is planned through {hole}; re-dock there.", color="red"
            )
            return
        path, speed, closed = plan.points_m, plan.speed_m_s, plan.closed
        ids: list[int] = []
        posted = self._post(lambda c: ids.append(svc.run_path(c, path, speed, closed)))
        if posted and self.recordings is not None:
            self.recordings.note_path(ids[0], path, speed, closed)  # the path's waypoints into a recording

    # ---------------------------------------------------------------- recording ---------------
    def _add_record_controls(self) -> tuple[Any, Any, Any]:
        """The "Recording" folder: record / stop (any client may record) and the elapsed time and size."""
        gui = self.client.gui
        with gui.add_folder("Recording"):
            record = gui.add_button("Record", icon=viser.Icon.PLAYER_RECORD, hint="Telemetry (MCAP) and this 3D scene")
            stop = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP, disabled=True)
            status = gui.add_markdown("not recording")
        record.on_click(self._on_record)
        stop.on_click(self._on_stop_recording)
        return record, stop, status

    def _on_record(self, _: Any) -> None:
        if not self.authorized:
            view_only_notice(self.client)
            return
        try:
            info = self.recordings.start(started_by=client_name(self.client.client_id))
        except Exception as exc:  # noqa: BLE001 - refused (one runs already) or the disk failed
            self.client.add_notification("Not recording", str(exc), auto_close_seconds=5.0, color="red")
            return
        self.client.add_notification("Recording", f"Recording {info.id}", auto_close_seconds=3.0)

    def _on_stop_recording(self, _: Any) -> None:
        active = self.recordings.active
        if active is None:
            return
        try:
            info = self.recordings.stop(active.id)
        except Exception as exc:  # noqa: BLE001 - e.g. the disk is full: tell, keep the GUI alive
            self.client.add_notification("Recording not saved", str(exc), auto_close_seconds=8.0, color="red")
            return
        if info.state == "failed":
            self.client.add_notification(
                "Recording failed", f"{info.id}: {info.error}", auto_close_seconds=15.0, color="red"
            )
            return
        self.client.add_notification(
            "Recording saved",
            f"{info.id}: {info.duration_s:.1f} s, {info.size_bytes / 1e6:.1f} MB — replay at /recordings/{info.id}"
            + (f" ({info.error})" if info.error else ""),
            auto_close_seconds=8.0,
        )

    # ---------------------------------------------------------------- refresh -----------------
    def update(self, snap: Snapshot, history: FloatArray | None) -> None:
        """Refresh status, checkbox, readout, recording controls from ``snap``; the plot from
        ``history`` (rows: t [s], tip error [mm], RCM distance [mm]; None: leave the plot)."""
        me = client_name(self.client.client_id)
        if not self.authorized:
            who = f"held by **{snap.holder}**" if snap.holder else "free"
            who += f"  \n👁 **View only** ({me}). {VIEW_ONLY_TEXT}"
        elif snap.holder is None:
            who = "free — press *Take control*"
        elif snap.holder == me:
            who = f"**you** ({me})"
        else:
            who = f"held by **{snap.holder}** (you are {me}, view only)"
        status = f"**Control:** {who}" + ("  \n🛑 **E-STOP latched**" if snap.estop else "")
        if snap.fault:
            status += f"  \n⚠️ **Fault:** {snap.fault}"
        if not snap.enabled and snap.stop_reason and snap.holder == me:
            status += f"  \n**Motion stopped:** {snap.stop_reason}"
        self._set_if_changed("status", self.status, "content", status)
        if not self.authorized:
            self._update_readout(snap, history)
            return
        if self.enable.value != snap.enabled and snap.seq >= self.enable_from_seq:
            self.enable.value = snap.enabled
        self._update_readout(snap, history)
        if self.record is not None:
            self._update_record_controls(self.record)

    def _update_readout(self, snap: Snapshot, history: FloatArray | None) -> None:
        loop_hz = 1.0 / snap.period_mean_s if snap.period_mean_s > 0 else 0.0
        text = (
            f"| | |\n|---|---|\n"
            f"| mode | {snap.mode} |\n"
            f"| tip error | {snap.tip_error_m * 1e3:.3f} mm |\n"
            f"| RCM distance | {snap.rcm_distance_m * 1e3:.3f} / {snap.eps_m * 1e3:.2f} mm |\n"
            f"| cable | {snap.cable_m * 1e3:.3f} mm |\n"
            f"| solve / step | {snap.solve_us:.0f} / {snap.step_us:.0f} µs |\n"
            f"| loop | {loop_hz:.1f} Hz (max period {snap.period_max_s * 1e3:.2f} ms) |\n"
            f"| solver | {snap.status} {snap.message} |\n"
            f"| hole | {self.service.holes[snap.hole_index].name} |\n"
            f"| robot | {'hardware' if snap.hardware else 'simulation'}: arm {snap.arm_link}, "
            f"cable {snap.cable_link} |\n"
            f"| path | {snap.path_progress * 100:.0f} % |\n"
            f"| {wall_readout(snap)} |"
        )
        if self.coverage is not None:
            text += f"\n| {coverage_readout(self.coverage)} |"
        self._set_if_changed("readout", self.readout, "content", text)
        if history is not None and len(history) > 1:
            self.plot.data = (history[:, 0] - history[-1, 0], history[:, 1], history[:, 2])

    def _update_record_controls(self, controls: tuple[Any, Any, Any]) -> None:
        record, stop, status = controls
        active = self.recordings.active
        self._set_if_changed("rec_status", status, "content", record_status(active))
        self._set_if_changed("rec_on", record, "disabled", active is not None)
        self._set_if_changed("rec_off", stop, "disabled", active is None)

    def _set_if_changed(self, key: str, handle: Any, attr: str, value: Any) -> None:
        if self.last.get(key) != value:
            setattr(handle, attr, value)
            self.last[key] = value
