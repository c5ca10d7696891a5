"""Network helpers of the tests and benchmarks."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on the loopback that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
