"""The CANopen cable driver against the peer in another process, over python-can's udp_multicast bus."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Iterator

import pytest

from tests.hardware.cable_peer_process import PeerProcess
from tests.support.wait import wait_until
from workstation.hardware.base import LinkState
from workstation.hardware.cable_canopen import CanopenCable


@pytest.fixture
def make_peer() -> Iterator[Callable[..., PeerProcess]]:
    peers: list[PeerProcess] = []

    def make(*extra: str, initial_position: int = 0) -> PeerProcess:
        peers.append(PeerProcess(*extra, initial_position=initial_position))
        return peers[-1]

    yield make
    for p in peers:
        p.close()


@pytest.fixture
def drivers() -> Iterator[list[CanopenCable]]:
    made: list[CanopenCable] = []
    yield made
    for d in made:
        d.close()


def test_across_processes_motion_fault_reset_and_range(make_peer, drivers) -> None:
    peer = make_peer(initial_position=500)
    drv = CanopenCable(peer.config())
    drivers.append(drv)
    drv.connect()
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.offset_counts == 500

    def goes_to(q_m: float, expect_m: float | None = None) -> Callable[[], bool]:
        def pred() -> bool:
            drv.command(q_m)
            return abs(drv.state().position_m - (q_m if expect_m is None else expect_m)) < 1e-7

        return pred

    wait_until(goes_to(0.002), 2.0, "2 mm read back")
    peer.proc.send_signal(signal.SIGUSR1)  # peer-only hook: fault 0x8611
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and "0x8611" in s.fault and s, 2.0, "FAULT")
    assert "following error" in st.fault
    drv.reset()
    assert drv.state().link is LinkState.READY, drv.state().fault
    wait_until(goes_to(0.012, expect_m=0.009), 2.0, "a 12 mm target clamped to 9 mm")
    summary = peer.summary()
    assert summary["position_counts"] == 500 + round(0.009 * drv.config.counts_per_m)
    assert summary["min_target_counts"] is not None and summary["max_target_counts"] is not None
    assert summary["min_target_counts"] >= 500  # type: ignore[operator]
    assert summary["max_target_counts"] == 500 + round(0.009 * drv.config.counts_per_m)
    # and the peer leaving shows as FAULT
    wait_until(lambda: drv.state().link is LinkState.FAULT, 1.0, "FAULT after the peer exited")


def test_killed_peer_is_a_fault_within_the_status_timeout(make_peer, drivers) -> None:
    peer = make_peer("--no-csp")
    drv = CanopenCable(peer.config(status_timeout_s=0.2))
    drivers.append(drv)
    drv.connect()
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.mode == "pp"
    drv.command(0.009)
    wait_until(lambda: drv.state().position_m > 0.001, 2.0, "motion")
    peer.proc.kill()
    t0 = time.monotonic()
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 2.0, "FAULT after the kill")
    assert time.monotonic() - t0 <= 0.2 + 0.25  # the timeout plus scheduling slack on a busy machine
    assert "no status" in st.fault
    drv.command(0.005)  # never raises on a dead link
    assert drv.state().link is LinkState.FAULT


def test_unplugged_peer_is_a_fault_and_reset_recovers_once_it_is_back(make_peer, drivers) -> None:
    peer = make_peer(initial_position=-200)
    drv = CanopenCable(peer.config(status_timeout_s=0.2, connect_timeout_s=1.0, sdo_timeout_s=0.2))
    drivers.append(drv)
    drv.connect()
    assert drv.state().link is LinkState.READY, drv.state().fault
    wait_until(lambda: (drv.command(0.001), abs(drv.state().position_m - 0.001) < 1e-7)[1], 2.0, "1 mm")
    peer.proc.send_signal(signal.SIGUSR2)  # peer-only hook: silent, as if unplugged (state kept)
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 2.0, "FAULT when unplugged")
    assert "no status" in st.fault
    t0 = time.monotonic()
    drv.reset()  # still unplugged: reconnecting fails, within the connect timeout
    assert time.monotonic() - t0 < 1.0 + 0.2 + 0.5
    assert drv.state().link is LinkState.FAULT and "connect failed" in drv.state().fault
    peer.proc.send_signal(signal.SIGUSR2)  # plugged in again
    drv.reset()
    st = drv.state()
    assert st.link is LinkState.READY, st.fault
    assert drv.offset_counts == -200  # the drive kept running: the zero is kept
    assert abs(st.position_m - 0.001) < 1e-7
    wait_until(lambda: (drv.command(0.002), abs(drv.state().position_m - 0.002) < 1e-7)[1], 2.0, "2 mm")
