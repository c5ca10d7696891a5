"""The control lease: at most one client at a time may move the robot (the e-stop is open to all),
and the holder's last sign of life, which the loop's deadman judges.

Every request of the holder (a command, ``take``, or an explicit heartbeat) stamps ``beat_s``;
reads never do. A heartbeat may also arrive as a bare time (``beat_at``: the control process's
proxy writes the holder's heartbeats into shared memory instead of a pipe call).

Not thread-safe on its own: ``ControlService`` calls it under its request lock, judges
``beat_s`` every period and stops motion itself when the lease is given back or lapses.
"""

from __future__ import annotations

from workstation.service.errors import NotHolderError

#: While motion is enabled the holder must send a command or a heartbeat at least this often [s].
DEADMAN_S = 0.5


class ControlLease:
    """Who holds control (one client id, or nobody: None) and when the holder last spoke."""

    def __init__(self) -> None:
        self.holder: str | None = None
        #: The holder's last command or heartbeat, on the service's clock [s].
        self.beat_s = 0.0

    def take(self, client_id: str, now_s: float) -> None:
        """Take the lease (idempotent for the holder); ``NotHolderError`` if another client holds it."""
        if self.holder is not None and self.holder != client_id:
            raise NotHolderError(f"control is held by {self.holder}")
        self.holder = client_id
        self.beat_s = now_s

    def require(self, client_id: str, now_s: float | None = None) -> None:
        """``NotHolderError`` unless ``client_id`` holds the lease; with ``now_s`` [s] the request
        counts as the holder's heartbeat."""
        if self.holder != client_id:
            raise not_holder(client_id, self.holder)
        if now_s is not None:
            self.beat_s = now_s

    def beat_at(self, t_s: float) -> None:
        """A heartbeat of the holder sent at ``t_s`` [s], judged by its time alone: it counts only
        if it is newer than the holder's last sign of life. A beat of a former holder is older than
        the new holder's ``take`` (the lease changes hands only after a release), so it never counts."""
        if self.holder is not None and t_s > self.beat_s:
            self.beat_s = t_s

    def silent_for(self, now_s: float) -> float:
        """Seconds since the holder's last command or heartbeat (0 when nobody holds the lease)."""
        return 0.0 if self.holder is None else max(0.0, now_s - self.beat_s)

    def release(self, client_id: str) -> None:
        """Give the lease back (the holder only)."""
        self.require(client_id)
        self.holder = None

    def client_disconnected(self, client_id: str) -> bool:
        """A client went away: if it held the lease, nobody does now. True if it held it."""
        if self.holder != client_id:
            return False
        self.holder = None
        return True


def not_holder(client_id: str, holder: str | None) -> NotHolderError:
    """The error for a request of ``client_id`` while ``holder`` holds the lease (None: nobody)."""
    who = "nobody" if holder is None else holder
    return NotHolderError(f"{client_id} does not hold control (held by {who}); take control first")
