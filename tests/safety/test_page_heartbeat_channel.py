"""A holder page's heartbeat channel closing (the page closed, its network went) disables motion at
once, not 0.5 s later by the deadman. On real sockets: a page is played by two websocket clients,
its viser connection through the front with the token and its heartbeat channel beating every 0.1 s."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.support.net import free_port
from tests.support.wait import wait_until
from workstation.scene.client import client_name
from workstation.scene.front import HEARTBEAT_PATH
from workstation.service.lease import DEADMAN_S

SUBPROTOCOL = f"viser-v{viser.__version__}"
SESSION = "5d" * 16


@pytest.fixture(scope="module")
def ws() -> Iterator[Any]:
    from workstation.app.serve import start_workstation

    w = start_workstation(port=free_port(), rate_hz=125.0)
    yield w
    w.close()


def _drain(c: Any) -> None:
    with contextlib.suppress(ConnectionClosed, OSError):
        while True:
            c.recv()


def test_the_holders_heartbeat_channel_closing_disables_motion_at_once(ws: Any) -> None:
    own = f"http://127.0.0.1:{ws.port}"
    query = f"sdm_session={SESSION}&sdm_token={ws.token}"
    with connect(f"ws://127.0.0.1:{ws.port}/?{query}", origin=own, subprotocols=[SUBPROTOCOL], max_size=None) as page:
        threading.Thread(target=_drain, args=(page,), daemon=True).start()
        wait_until(lambda: ws.viewer.client_of_session(SESSION) is not None, 10, "the viser client")
        holder = client_name(ws.viewer.client_of_session(SESSION))
        beats = connect(f"ws://127.0.0.1:{ws.port}{HEARTBEAT_PATH}?session={SESSION}", origin=own)
        stop = threading.Event()

        def beat() -> None:
            with contextlib.suppress(ConnectionClosed, OSError):
                while not stop.wait(0.1):
                    beats.send("1")

        beater = threading.Thread(target=beat, daemon=True)
        beater.start()
        svc = ws.service
        svc.take_control(holder)
        svc.enable(holder)
        time.sleep(1.0)  # the page's own beats keep motion enabled
        snap = svc.snapshot()
        assert snap.enabled, snap.stop_reason
        seq = snap.seq
        stop.set()
        beater.join()
        beats.close()
        t_closed = time.time()
        wait_until(lambda: not svc.snapshot().enabled, 3.0, "motion disabled")
        trip = next(s for s in svc.snapshots_since(seq) if not s.enabled)
        assert trip.stop_reason == f"the heartbeat channel of {holder}'s page closed", trip.stop_reason
        assert trip.wall_s - t_closed < DEADMAN_S, trip.wall_s - t_closed
        assert svc.holder == holder  # its viser connection is still there: it keeps the lease
        svc.release_control(holder)
