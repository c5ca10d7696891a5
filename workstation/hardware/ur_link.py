"""Socket helpers of the ur_rtde arm driver: reachability probe, TCP_NODELAY, hang-up watch.

ur_rtde owns its RTDE sockets; these helpers find them through ``/proc/self/fd`` (Linux) to turn
Nagle's algorithm off and to poll them for a hang-up before each use (docs/ur-driver.md).
"""

from __future__ import annotations

import contextlib
import os
import select
import socket


def probe(host: str, port: int, timeout_s: float) -> str | None:
    """None if a TCP connection to host:port opens within timeout_s, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as exc:
        return f"cannot reach {host}:{port} ({exc})"


def set_tcp_nodelay(host: str, port: int) -> list[int]:
    """Set TCP_NODELAY on this process's TCP sockets connected to host:port; their fds (Linux)."""
    try:
        addrs = {ai[4][0] for ai in socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_STREAM)}
        fds = [int(f) for f in os.listdir("/proc/self/fd")]
    except OSError:
        return []
    found = []
    for fd in fds:
        try:
            dup = os.dup(fd)
        except OSError:
            continue
        try:
            s = socket.socket(fileno=dup)  # takes ownership of dup
        except OSError:
            os.close(dup)
            continue
        with s, contextlib.suppress(OSError):
            if s.family == socket.AF_INET and s.type == socket.SOCK_STREAM:
                peer = s.getpeername()
                if peer[1] == port and peer[0] in addrs:
                    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    found.append(fd)
    return found


class HangupWatch:
    """Whether the robot has closed either RTDE connection, from the sockets themselves: one
    ``poll`` with zero timeout for ``POLLRDHUP``/``POLLHUP``/``POLLERR`` on ur_rtde's fds.

    ur_rtde's own ``isConnected()`` turns False only once its receive thread has handled the
    error; a ``servoJ`` sent before that reconnects inside the call, blocking with the GIL held.
    The fds are ur_rtde's, not owned here: should one be closed and its number reused, a file or
    a live socket reads as not hung up (no false fault)."""

    _HUNG = select.POLLRDHUP | select.POLLHUP | select.POLLERR

    def __init__(self, fds: list[int]) -> None:
        self._poll = select.poll()
        for fd in fds:
            self._poll.register(fd, select.POLLRDHUP)

    def hung_up(self) -> bool:
        try:
            return any(ev & self._HUNG for _, ev in self._poll.poll(0))
        except OSError:
            return False
