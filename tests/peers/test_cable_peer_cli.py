"""The cable peer's command line (``workstation peers cable``): its options, seen by the driver."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from tests.hardware.cable_peer_process import PeerProcess
from tests.support.wait import wait_until
from workstation.hardware.base import LinkState
from workstation.hardware.cable_canopen import CanopenCable
from workstation.peers.cable_peer import main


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


def test_fault_after_option_faults_the_peer_with_the_given_code(make_peer, drivers) -> None:
    peer = make_peer("--fault-after", "2.0", "--fault-code", "0x2310")  # after connect (< 1 s)
    drv = CanopenCable(peer.config())
    drivers.append(drv)
    drv.connect()
    assert drv.state().link is LinkState.READY, drv.state().fault
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 5.0, "the timed fault")
    wait_until(lambda: "0x2310" in drv.state().fault, 1.0, "the error code")
    assert "overcurrent" in drv.state().fault, st
    drv.reset()
    assert drv.state().link is LinkState.READY, drv.state().fault


def test_a_node_id_out_of_range_is_refused_before_joining_the_bus(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--node-id", "0"]) == 2
    assert "--node-id must be in 1..127" in capsys.readouterr().err
