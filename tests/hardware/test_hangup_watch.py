"""``ur_link.HangupWatch``: a closed TCP peer reads as hung up at once; a live one, a file or a
closed fd do not (no false fault)."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from workstation.hardware.ur_link import HangupWatch


def _pair() -> tuple[socket.socket, socket.socket]:
    srv = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(srv.getsockname())
    peer, _ = srv.accept()
    srv.close()
    return client, peer


def _soon(cond, timeout_s: float = 2.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.001)
    return True


def test_a_peer_that_closes_is_seen_and_a_live_one_is_not() -> None:
    client, peer = _pair()
    live_client, live_peer = _pair()
    try:
        watch = HangupWatch([client.fileno(), live_client.fileno()])
        assert not watch.hung_up()
        peer.sendall(b"data")  # unread data is not a hang-up
        assert _soon(lambda: client.recv(4, socket.MSG_PEEK) == b"data")
        assert not watch.hung_up()
        peer.close()  # the robot's side goes (FIN)
        assert _soon(watch.hung_up)
        assert not HangupWatch([live_client.fileno()]).hung_up()
    finally:
        for s in (client, live_client, live_peer):
            s.close()


def test_a_reset_connection_is_seen() -> None:
    client, peer = _pair()
    try:
        peer.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        peer.close()  # RST, as when the process is killed with unread data or linger 0
        watch = HangupWatch([client.fileno()])
        assert _soon(watch.hung_up)
    finally:
        client.close()


def test_a_file_or_a_closed_fd_is_not_a_hang_up(tmp_path: Path) -> None:
    fd = os.open(tmp_path / "f", os.O_CREAT | os.O_RDWR)
    closed = os.open(tmp_path / "g", os.O_CREAT | os.O_RDWR)
    os.close(closed)
    try:
        assert not HangupWatch([fd, closed]).hung_up()
        assert not HangupWatch([]).hung_up()
    finally:
        os.close(fd)
