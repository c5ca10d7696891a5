"""The per-app state of the API: the service, the token, REST leases and their activity, paths, recordings,
the lesion's coverage.

One ``ApiContext`` per app (``app.state.api``); the routers are built from it. It answers the
token check, issues each REST lease its own secret ``lease_id`` (the holder's commands carry it
as ``X-Lease-Id``; the public holder name is ``rest#N`` or ``rest:<X-Client-Id>#N``), keeps the
holder's last command (silent for longer than ``lease_timeout_s``: the lease lapses), checks
targets against the tool's reach, and remembers the last ``PATHS_KEPT`` paths for their progress.
"""

from __future__ import annotations

import math
import secrets
import tempfile
import threading
import time
from dataclasses import dataclass

from pydantic import BaseModel

from workstation.api.errors import ApiError
from workstation.api.schemas import PathStatus
from workstation.control import Polyline, ToolWorkspace
from workstation.core import state_out
from workstation.recording import RecordingManager
from workstation.service import ControlPort, CoverageTracker, Reach

#: Paths whose geometry the API remembers for ``GET /paths/{id}``.
PATHS_KEPT = 256


def is_rest_id(client_id: str) -> bool:
    """True for the service ids of REST callers (``rest``, ``rest:<label>``, holders ``…#N``)."""
    return client_id == "rest" or client_id.startswith(("rest:", "rest#"))


def caller_name(label: str | None) -> str:
    """The service id of a REST caller without a lease (never a holder: holders end in ``#N``)."""
    return "rest" if label is None else f"rest:{label}"


@dataclass
class PathMeta:
    """A posted path's geometry and speed [m/s]."""

    line: Polyline
    speed_m_s: float


class ApiContext:
    """The app's state (see the module docstring).

    Args:
        service: the control service.
        token: the bearer token.
        lease_timeout_s: a REST lease holder silent this long loses the lease [s].
        recordings: the recording sessions; None: its own, telemetry only, in a temporary folder
            that ``close`` removes.
        scene_port: port of the viser scene, reported by ``/health`` (None: not served).
        coverage: the lesion's coverage tracker (shared with the scene); None: its own, run by the
            app's lifespan (``start_coverage``, stopped by ``close``).
    """

    def __init__(
        self,
        service: ControlPort,
        token: str,
        lease_timeout_s: float,
        recordings: RecordingManager | None = None,
        scene_port: int | None = None,
        coverage: CoverageTracker | None = None,
    ) -> None:
        if not (math.isfinite(lease_timeout_s) and lease_timeout_s > 0):
            raise ValueError(f"lease_timeout_s must be positive, got {lease_timeout_s}")
        self.service = service
        self.token = token
        self.lease_timeout_s = float(lease_timeout_s)
        self.scene_port = scene_port
        self.lock = threading.Lock()
        self.last_request: dict[str, float] = {}
        self.in_flight: dict[str, int] = {}
        self.paths: dict[int, PathMeta] = {}
        self.reach = Reach(service)
        #: Issued lease ids → the holder name they stand for (only the current holder's is kept).
        self._leases: dict[str, str] = {}
        self._lease_count = 0
        self.started = time.monotonic()
        self.lease_expiries = 0
        self._own_coverage = coverage is None
        self.coverage = coverage if coverage is not None else CoverageTracker(service)
        self._own_dir: tempfile.TemporaryDirectory[str] | None = None
        if recordings is None:
            self._own_dir = tempfile.TemporaryDirectory(prefix="sdm-recordings-")
            recordings = RecordingManager(service, self._own_dir.name, coverage=self.coverage)
        self.recordings = recordings

    def start_coverage(self) -> None:
        """Start the context's own coverage tracker (a shared one runs already)."""
        if self._own_coverage:
            self.coverage.start()

    def close(self) -> None:
        """Stop and remove the context's own recordings and coverage tracker (shared ones are left to their owner)."""
        if self._own_coverage:
            self.coverage.stop()
        if self._own_dir is not None:
            self.recordings.close()
            self._own_dir.cleanup()

    # -- auth and the lease timeout ------------------------------------------------------------
    def token_ok(self, given: str | None) -> bool:
        return given is not None and secrets.compare_digest(given.encode(), self.token.encode())

    # -- REST leases -----------------------------------------------------------------------------
    def lease_holder_name(self, lease_id: str | None) -> str | None:
        """The holder name an issued ``lease_id`` stands for (None: not issued, or forgotten)."""
        if lease_id is None:
            return None
        with self.lock:
            return self._leases.get(lease_id)

    def lease_id_of(self, name: str) -> str | None:
        """The lease id issued for the holder name ``name`` (None if none is kept)."""
        with self.lock:
            return next((lid for lid, n in self._leases.items() if n == name), None)

    def take_lease(self, label: str | None) -> tuple[str, str]:
        """Take the service's lease for a new REST lease: returns (lease id, holder name).
        ``NotHolderError`` (→ 409) if someone holds it."""
        with self.lock:
            self._lease_count += 1
            name = f"{caller_name(label)}#{self._lease_count}"
        lease_id = secrets.token_urlsafe(18)
        self.service.take_control(name)
        with self.lock:
            holder = self.service.holder
            self._leases = {lid: n for lid, n in self._leases.items() if n == holder}
            self._leases[lease_id] = name
            self.last_request[name] = time.monotonic()
        return lease_id, name

    def forget_lease(self, name: str) -> None:
        """Drop the lease id(s) of ``name`` (released or lapsed)."""
        with self.lock:
            self._leases = {lid: n for lid, n in self._leases.items() if n != name}
            self.last_request.pop(name, None)

    def begin(self, client_id: str) -> None:
        """A command of ``client_id`` starts: it counts as activity until it ends."""
        with self.lock:
            self.last_request[client_id] = time.monotonic()
            self.in_flight[client_id] = self.in_flight.get(client_id, 0) + 1

    def end(self, client_id: str) -> None:
        with self.lock:
            self.last_request[client_id] = time.monotonic()
            n = self.in_flight.get(client_id, 1) - 1
            if n > 0:
                self.in_flight[client_id] = n
            else:
                self.in_flight.pop(client_id, None)

    def expire_lease(self) -> bool:
        """Release the lease of a silent REST holder; True if it did."""
        holder = self.service.holder
        if holder is None or not is_rest_id(holder):
            return False
        with self.lock:
            seen = self.last_request.get(holder, self.started)
            busy = self.in_flight.get(holder, 0) > 0
        if busy or time.monotonic() - seen <= self.lease_timeout_s:
            return False
        self.service.client_disconnected(holder)
        self.forget_lease(holder)
        self.lease_expiries += 1
        return True

    def require_holder(self, client_id: str) -> None:
        """409 naming the holder unless ``client_id`` holds the lease."""
        if self.service.holder != client_id:
            hint = "" if "#" in client_id else " (send the lease_id of POST /api/v1/control as X-Lease-Id)"
            raise ApiError(409, "not_holder", f"{client_id} does not hold control{hint}", holder=self.service.holder)

    # -- reachability --------------------------------------------------------------------------
    def workspace(self) -> ToolWorkspace:
        """The tool's reachable workspace for the current entry and entry cone (cached)."""
        return self.reach.workspace()

    # -- paths ---------------------------------------------------------------------------------
    def remember_path(self, path_id: int, line: Polyline, speed_m_s: float) -> None:
        """Keep a posted path's geometry (the oldest is forgotten beyond ``PATHS_KEPT``)."""
        with self.lock:
            self.paths[path_id] = PathMeta(line, speed_m_s)
            while len(self.paths) > PATHS_KEPT:
                del self.paths[next(iter(self.paths))]

    def path_status(self, path_id: int) -> PathStatus:
        """A path's progress: the loop's outcome once it ended, else the live snapshot (404 if unknown)."""
        meta = self.paths.get(path_id)
        if meta is None:
            raise ApiError(404, "not_found", f"no path with id {path_id} (ids come from POST /paths)", "path.path_id")
        outcome = self.service.path_outcome(path_id)
        if outcome is not None:
            state, fraction = outcome
        else:
            snap = self.service.snapshot()
            fraction = snap.path_progress if snap.path_id == path_id else 0.0  # else not picked up yet
            if not snap.enabled:  # posted while disabled: it runs when the holder enables motion
                state = "waiting"
            else:
                state = "running" if fraction > 0 else "approaching"
        fraction = min(max(float(fraction), 0.0), 1.0)
        line = meta.line
        return PathStatus(
            id=path_id,
            index=line.segment_index(fraction * line.length_m),
            fraction=fraction,
            state=state,  # type: ignore[arg-type]
            length_m=line.length_m,
            speed_m_s=meta.speed_m_s,
        )

    def fresh_state(self, timeout_s: float = 0.25) -> BaseModel:
        """The state after the next period (so a command's effect shows), or the latest one."""
        svc = self.service
        seq0 = svc.snapshot().seq
        if svc.running:
            t_end = time.monotonic() + timeout_s
            while svc.snapshot().seq <= seq0 + 1 and time.monotonic() < t_end:
                time.sleep(svc.period_s / 2)
        return state_out(svc.snapshot())
