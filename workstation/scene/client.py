"""A browser client's requests to the control service: its id there, and the refusals shown to it."""

from __future__ import annotations

from collections.abc import Callable

import viser

from workstation.service import ControlPort, ServiceError


def client_name(client_id: int) -> str:
    """The service's id for a browser client."""
    return f"client {client_id}"


def post(client: viser.ClientHandle | None, fn: Callable[[str], object]) -> bool:
    """Run a service request for ``client``; a refusal is shown to that client."""
    if client is None:
        return False
    try:
        fn(client_name(client.client_id))
        return True
    except ServiceError as exc:
        client.add_notification("Refused", str(exc), auto_close_seconds=5.0, color="red")
        return False


def holder_or_tell(service: ControlPort, client: viser.ClientHandle | None, client_id: int | None) -> bool:
    """True if ``client_id`` holds control; otherwise tell ``client`` (if given) who does."""
    if client_id is None:
        return False
    if service.holder == client_name(client_id):
        return True
    if client is not None:
        holder = service.holder
        client.add_notification(
            "View only",
            f"Control is held by {holder}." if holder else "Take control first.",
            auto_close_seconds=4.0,
            color="yellow",
        )
    return False


#: What a page without the token is told when it tries more than watching and the E-STOP.
VIEW_ONLY_TEXT = (
    "This page is view only (scene, state, E-STOP). To control the robot, open the address "
    "`workstation serve` printed, with its ?token=."
)


def view_only_notice(client: viser.ClientHandle) -> None:
    """Tell a view-only client why nothing happened."""
    client.add_notification("View only", VIEW_ONLY_TEXT, auto_close_seconds=6.0, color="yellow")
