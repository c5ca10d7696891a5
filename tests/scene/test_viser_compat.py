"""The viser internals the scene relies on (``workstation/scene/viser_compat.py``) are where they
were: this fails loudly when a viser upgrade moves them (then fix viser_compat and the pin)."""

from __future__ import annotations

from pathlib import Path

import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.support.wait import wait_until
from workstation.scene.access import viser_index
from workstation.scene.viser_compat import REFUSED, VISER_VERSION, guard_connections

ROOT = Path(__file__).resolve().parents[2]


def test_viser_is_the_pinned_version() -> None:
    assert viser.__version__ == VISER_VERSION
    assert f'"viser=={VISER_VERSION}"' in (ROOT / "pyproject.toml").read_text()


def test_the_guard_sees_each_connections_request_path_before_viser_sends_anything() -> None:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    seen: list[tuple[int, str]] = []
    guard_connections(server, lambda cid, path: seen.append((cid, path)) or "ok" in path)
    sub = [f"viser-v{viser.__version__}"]
    try:
        url = f"ws://127.0.0.1:{server.get_port()}"
        with connect(url + "/?ok=1", subprotocols=sub, max_size=None) as c:
            assert c.recv(timeout=10)  # admitted: viser's scene follows
        with connect(url + "/?no=1", subprotocols=sub, max_size=None) as c, pytest.raises(ConnectionClosed) as closed:
            c.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == REFUSED  # nothing before the close
        wait_until(lambda: len(seen) == 2, 5, "both connections checked")
        assert [p for _, p in seen] == ["/?ok=1", "/?no=1"] and seen[0][0] != seen[1][0]
    finally:
        server.stop()


def test_the_page_still_has_the_head_our_script_goes_first_in() -> None:
    """``front.scene_page`` puts the access script first in viser's ``<head>``, before viser's loader.
    (That viser's client still tells its worker the URL as ``set_server`` is what the browser tests
    show: a page opened with the token takes control only if the rewritten URL reached the server.)"""
    html = viser_index().read_text(encoding="utf-8")
    assert html.count("<head>") == 1 and html.index("<head>") < html.index("<script data-p="), "viser's page changed"
