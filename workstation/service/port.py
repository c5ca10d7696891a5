"""The contract between the control loop and its users (the scene, the API, recorders, serve).

``ControlPort`` is what they may use; the loop on a thread (``ControlService``) and the loop in
its own process (``ControlProcess``) both satisfy it (checked by mypy in ``loop_process``).
``ControlRequests`` holds the calls that post requests to the loop: the child process serves
exactly these by name (``request_names``), so a request added here is served there.
Requests that move the robot need the control lease; refusals raise ``errors.ServiceError``.
Every request of the holder counts as its heartbeat (the deadman, ``lease.DEADMAN_S``); reads don't.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from workstation.control import ControllerSettings, FixtureSpec
from workstation.core import Anatomy, ClosedSurface, FloatArray, ScrewHole, Snapshot
from workstation.kinematics import RobotModel


class ControlRequests(Protocol):
    """The requests (``ControlService`` documents each)."""

    def take_control(self, client_id: str) -> None: ...

    def release_control(self, client_id: str) -> None: ...

    def client_disconnected(self, client_id: str) -> None: ...

    def heartbeat(self, client_id: str) -> None: ...

    def enable(self, client_id: str) -> None: ...

    def disable(self, client_id: str, reason: str = "") -> None: ...

    def estop(self, client_id: str | None = None) -> None: ...

    def reset_estop(self, client_id: str) -> None: ...

    def set_target(self, client_id: str, target_m: Sequence[float] | FloatArray) -> None: ...

    def run_path(
        self,
        client_id: str,
        points_m: FloatArray | Sequence[Sequence[float]],
        speed_m_s: float | None = None,
        closed: bool = False,
    ) -> int: ...

    def stop_path(self, client_id: str) -> None: ...

    def redock(self, client_id: str, hole_index: int) -> None: ...

    def update_settings(self, client_id: str, **changes: float | int) -> ControllerSettings: ...

    def set_fixtures(self, client_id: str, spec: FixtureSpec) -> FixtureSpec: ...

    def path_outcome(self, path_id: int) -> tuple[str, float] | None: ...


class ControlPort(ControlRequests, Protocol):
    """The requests, the published state and the fixed configuration of the loop."""

    def snapshot(self) -> Snapshot:
        """The latest published state (never blocks)."""
        ...

    def snapshots_since(self, seq: int) -> list[Snapshot]:
        """Every published snapshot newer than ``seq`` still kept, oldest first."""
        ...

    @property
    def holder(self) -> str | None:
        """Who holds the control lease."""
        ...

    @property
    def settings(self) -> ControllerSettings:
        """The controller settings (the latest accepted by ``update_settings``)."""
        ...

    @property
    def running(self) -> bool:
        """The loop runs."""
        ...

    @property
    def rate_hz(self) -> float: ...

    @property
    def period_s(self) -> float: ...

    @property
    def scheduling(self) -> str:
        """How the loop thread is scheduled ("normal", "SCHED_FIFO 40", or why that was refused)."""
        ...

    @property
    def anatomy(self) -> Anatomy: ...

    @property
    def holes(self) -> Sequence[ScrewHole]: ...

    @property
    def fixtures(self) -> FixtureSpec:
        """The virtual fixtures in force (the latest accepted by ``set_fixtures``)."""
        ...

    @property
    def lesion(self) -> ClosedSurface:
        """The lesion wall the snapshot's distances and the lesion fixtures use (world frame)."""
        ...

    @property
    def model(self) -> RobotModel:
        """The robot model the controller uses."""
        ...


def request_names() -> frozenset[str]:
    """The names of the ``ControlRequests`` methods."""
    members = vars(ControlRequests).items()
    return frozenset(name for name, member in members if not name.startswith("_") and callable(member))
