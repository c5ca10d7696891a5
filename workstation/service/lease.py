"""The control lease: at most one client at a time may move the robot (the e-stop is open to all).

Not thread-safe on its own: ``ControlService`` calls it under its request lock and stops motion
itself when the lease is given back or its holder goes away.
"""

from __future__ import annotations

from workstation.service.errors import NotHolderError


class ControlLease:
    """Who holds control: one client id, or nobody (None)."""

    def __init__(self) -> None:
        self.holder: str | None = None

    def take(self, client_id: str) -> None:
        """Take the lease (idempotent for the holder); ``NotHolderError`` if another client holds it."""
        if self.holder is not None and self.holder != client_id:
            raise NotHolderError(f"control is held by {self.holder}")
        self.holder = client_id

    def require(self, client_id: str) -> None:
        """``NotHolderError`` unless ``client_id`` holds the lease."""
        if self.holder != client_id:
            who = "nobody" if self.holder is None else self.holder
            raise NotHolderError(f"{client_id} does not hold control (held by {who}); take control first")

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
