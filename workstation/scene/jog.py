"""Jogging the target like a teleoperator: the page's keys / gamepad give a rate in the view's frame.

The page (``web_static/scene_access.js``) sends, on its heartbeat channel, the jog command
``(right, up, forward)`` ∈ [−1, 1]³ while its deadman (Space, or a gamepad shoulder button) is held,
every ``JOG_SEND_MS``, and zero at once on release. ``Jogger`` keeps each authorized client's last
command and, on its own thread at ``JOG_HZ``, moves that client's target by
``v_world = JOG_SPEED_M_S · (r·x_view + u·y_view + f·z_view) · dt``, the view's axes taken from the
client's camera (``x`` right, ``y`` up, ``z`` forward into the screen). A command older than
``JOG_STALE_S`` counts as zero, so a lost page stops the target too. Only the control holder's
page moves it, only to targets the tool can reach (``service.Reach``): a refusal stops the jog
until the deadman is pressed again.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from workstation.core import FloatArray
from workstation.scene.client import client_name
from workstation.service import ControlPort, Reach, ServiceError

#: Target speed at full deflection [m/s].
JOG_SPEED_M_S = 0.004
#: Jog thread rate [Hz].
JOG_HZ = 50.0
#: A command older than this counts as released [s] (the page repeats it every 50 ms).
JOG_STALE_S = 0.25


@dataclass
class _Jog:
    command: FloatArray
    t_s: float
    position: FloatArray | None = None  # the jogged target (None: start from the loop's target)
    refused: bool = False


def view_axes(position: FloatArray, look_at: FloatArray, up: FloatArray) -> FloatArray:
    """The camera's right, up and forward unit vectors (rows of a (3, 3) array, world frame)."""
    f = np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float)
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, dtype=float))
    n = float(np.linalg.norm(r))
    r = r / n if n > 1e-9 else np.cross(f, [1.0, 0.0, 0.0]) / np.linalg.norm(np.cross(f, [1.0, 0.0, 0.0]))
    u = np.cross(r, f)
    return np.stack([r, u, f])


class Jogger:
    """Moves each authorized client's target at the rate its page commands (see the module docstring).

    Args:
        service: the control service.
        camera_of: the view of a viser client id: ``(position, look_at, up)`` or None (gone).
        notify: ``notify(client_id, title, text)`` shows a refusal to that client.
    """

    def __init__(
        self,
        service: ControlPort,
        camera_of: Callable[[int], tuple[FloatArray, FloatArray, FloatArray] | None],
        notify: Callable[[int, str, str], None],
        reach: Reach | None = None,
    ) -> None:
        self.service = service
        self.reach = reach or Reach(service)
        self._camera_of = camera_of
        self._notify = notify
        self._jogs: dict[int, _Jog] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def command(self, client_id: int, command: FloatArray) -> None:
        """The page of ``client_id`` (authorized) commands ``(right, up, forward)`` (clipped to [−1, 1]);
        all zero: released. Called on the front's event loop: only stores it."""
        c = np.clip(np.nan_to_num(np.asarray(command, dtype=float)[:3]), -1.0, 1.0)
        with self._lock:
            jog = self._jogs.get(client_id)
            if not np.any(c):
                self._jogs.pop(client_id, None)  # released: the target stays where it is
            elif jog is None or time.monotonic() - jog.t_s >= JOG_STALE_S:  # a new press (or after a loss)
                self._jogs[client_id] = _Jog(c, time.monotonic())
            else:
                jog.command, jog.t_s = c, time.monotonic()

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._jogs.pop(client_id, None)

    def active(self, client_id: int) -> bool:
        """``client_id`` is jogging (a fresh non-zero command)."""
        with self._lock:
            jog = self._jogs.get(client_id)
            return jog is not None and not jog.refused and time.monotonic() - jog.t_s < JOG_STALE_S

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="scene-jog", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def step(self, dt_s: float) -> None:
        """Move every active jog's target by its rate over ``dt_s`` [s]."""
        now = time.monotonic()
        with self._lock:
            jogs = [(cid, j) for cid, j in self._jogs.items() if not j.refused and now - j.t_s < JOG_STALE_S]
        for cid, jog in jogs:
            self._step_one(cid, jog, dt_s)

    def _step_one(self, cid: int, jog: _Jog, dt_s: float) -> None:
        me = client_name(cid)
        if self.service.holder != me:
            jog.refused = True
            holder = self.service.holder
            self._notify(cid, "View only", f"Control is held by {holder}." if holder else "Take control first.")
            return
        cam = self._camera_of(cid)
        if cam is None:
            return
        if jog.position is None:
            jog.position = np.array(self.service.snapshot().target_m, dtype=float)
        v = JOG_SPEED_M_S * (jog.command @ view_axes(*cam))
        new = jog.position + v * dt_s
        why = self.reach.why_unreachable(new)
        if why is not None:
            jog.refused = True
            self._notify(cid, "Target refused", f"outside the reachable workspace: {why}")
            return
        try:
            self.service.set_target(me, new)
        except ServiceError as exc:
            jog.refused = True
            self._notify(cid, "Refused", str(exc))
            return
        jog.position = new

    def _run(self) -> None:
        period = 1.0 / JOG_HZ
        last = time.monotonic()
        while not self._stop.wait(period):
            now = time.monotonic()
            try:
                self.step(min(now - last, 5 * period))
            except Exception as exc:  # noqa: BLE001 - keep jogging alive, report
                print(f"jog step failed: {exc!r}")
            last = now


def camera_tuple(client: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A viser client's camera as ``(position, look_at, up)`` (world)."""
    cam = client.camera
    return np.asarray(cam.position), np.asarray(cam.look_at), np.asarray(cam.up_direction)
