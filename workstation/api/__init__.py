"""The REST and WebSocket API (FastAPI): ``create_app`` for a control service, the token, and
``ApiServer``, the uvicorn thread that serves it.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "ApiServer": "server",
    "TokenError": "auth",
    "create_app": "app",
    "load_or_create_token": "auth",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.api.app import create_app
    from workstation.api.auth import TokenError, load_or_create_token
    from workstation.api.server import ApiServer
