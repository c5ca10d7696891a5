"""The CANopen cable driver against the CiA 402 peer on python-can's in-process ``virtual`` bus."""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

import pytest

from tests.hardware.cable_peer_process import SCALING
from tests.support.wait import stays_false, wait_until
from workstation.hardware.base import LinkState
from workstation.hardware.cable_canopen import CanopenCable
from workstation.hardware.cable_config import CableConfig
from workstation.peers.cable_peer import CablePeer

T = TypeVar("T")
_channels = itertools.count()
SPEED_M_S = 0.02  # fast moves keep the tests short
SLACK_S = 0.25  # scheduling slack on a busy shared 2-core machine (status gaps of ~170 ms were seen)


def _cable_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith(("cable-", "can.notifier"))]


@pytest.fixture(autouse=True)
def no_leaked_threads() -> Iterator[None]:
    yield
    wait_until(lambda: not _cable_threads(), 3.0, f"driver/peer threads to end: {_cable_threads()}")


@pytest.fixture
def channel() -> str:
    return f"cable-test-{next(_channels)}-{time.monotonic_ns()}"


@pytest.fixture
def make_peer(channel: str) -> Iterator[Callable[..., CablePeer]]:
    peers: list[CablePeer] = []

    def make(**kw: object) -> CablePeer:
        peer = CablePeer("virtual", channel, 5, **kw).start()  # type: ignore[arg-type]
        peers.append(peer)
        return peer

    yield make
    for p in peers:
        p.stop()


@pytest.fixture
def make_driver(channel: str) -> Iterator[Callable[..., CanopenCable]]:
    drivers: list[CanopenCable] = []

    def make(**kw: object) -> CanopenCable:
        settings: dict[str, object] = {"interface": "virtual", "channel": channel, "node_id": 5, **SCALING}
        settings["max_speed_m_s"] = SPEED_M_S
        settings["connect_timeout_s"] = 1.0
        # Generous link timeouts: these tests run on busy shared machines (detection tests set their own).
        settings["status_timeout_s"], settings["heartbeat_timeout_s"] = 0.5, 1.0
        settings.update(kw)
        drv = CanopenCable(CableConfig(**settings))  # type: ignore[arg-type]
        drivers.append(drv)
        drv.connect()
        return drv

    yield make
    for d in drivers:
        d.close()


# ------------------------------------------------------------------------------- bring-up
def test_connect_reaches_operation_enabled_with_csp_and_zero_at_enable(make_peer, make_driver) -> None:
    peer = make_peer(initial_position_counts=1234)
    drv = make_driver()
    st = drv.state()
    assert st.link is LinkState.READY, st.fault
    assert peer.drive_state == "OPERATION ENABLED"
    assert drv.mode == "csp" and peer.mode == 8
    assert drv.offset_counts == 1234  # zero "current": the position at enable is 0 m
    assert st.position_m == 0.0
    assert st.age_s() < 0.1


def test_profile_position_when_the_drive_has_no_csp(make_peer, make_driver) -> None:
    peer = make_peer(supports_csp=False)
    drv = make_driver()
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.mode == "pp" and peer.mode == 1


def test_demanding_csp_from_a_drive_without_it_is_a_fault(make_peer, make_driver) -> None:
    make_peer(supports_csp=False)
    st = make_driver(position_mode="csp").state()
    assert st.link is LinkState.FAULT
    assert "cyclic synchronous" in st.fault


def test_homing_zero_moves_the_drive_zero_to_the_home_position(make_peer, make_driver) -> None:
    peer = make_peer(initial_position_counts=5000)
    drv = make_driver(zero="homing", homing_method=37)
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.offset_counts == 0 and peer.position_counts == 0
    assert peer.mode == 8  # back in the position mode after homing


def test_status_on_sync_for_drives_without_an_event_timer(make_peer, make_driver) -> None:
    peer = make_peer(supports_csp=False)
    drv = make_driver(status_trigger="sync", tpdo_event_timer_ms=10)
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert peer.node is not None and peer.node.tpdo[1].trans_type == 1  # the drive sends on SYNC
    wait_until(lambda: (drv.command(0.003), abs(drv.state().position_m - 0.003) < 1e-7)[1], 1.0, "3 mm")
    assert drv._network is not None
    drv._network.sync.stop()  # no SYNC, no status: the link goes stale
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 2.0, "FAULT without SYNC")
    assert "no status" in st.fault


def test_connect_without_a_drive_is_a_fault_within_the_timeout(make_driver) -> None:
    t0 = time.monotonic()
    st = make_driver(connect_timeout_s=0.5, sdo_timeout_s=0.1).state()
    assert time.monotonic() - t0 < 2.0
    assert st.link is LinkState.FAULT
    assert "no answer from node 5" in st.fault


# --------------------------------------------------------------------------------- motion
@pytest.mark.parametrize("supports_csp", [True, False], ids=["csp", "pp"])
def test_command_moves_within_the_speed_limit_and_reads_back(make_peer, make_driver, supports_csp: bool) -> None:
    peer = make_peer(initial_position_counts=-777, supports_csp=supports_csp)
    drv = make_driver()
    goal_m = 0.004
    samples: list[tuple[float, float]] = []
    t0 = time.monotonic()
    deadline = t0 + 2.0
    while time.monotonic() < deadline:
        drv.command(goal_m)  # streamed like the control loop does
        st = drv.state()
        samples.append((st.stamp_s, st.position_m))
        if abs(st.position_m - goal_m) < 1e-7:
            break
        time.sleep(0.002)
    elapsed = time.monotonic() - t0
    assert abs(drv.state().position_m - goal_m) < 1e-7, f"did not arrive: {drv.state()}"
    assert drv.state().link is LinkState.MOVING
    assert elapsed >= 0.9 * goal_m / SPEED_M_S  # it cannot get there faster than the limit
    # The speed seen in the status stream stays within the limit (over ≥ 40 ms windows).
    for (ta, pa), (tb, pb) in itertools.combinations(samples, 2):
        if tb - ta >= 0.04:
            assert abs(pb - pa) / (tb - ta) <= 1.25 * SPEED_M_S, (ta, pa, tb, pb)
    assert peer.position_counts == drv.to_counts(goal_m) == -777 + round(goal_m * drv.config.counts_per_m)


def test_the_peer_receives_counts_scaled_by_counts_per_m(make_peer, make_driver) -> None:
    peer = make_peer(initial_position_counts=100)
    drv = make_driver(encoder_counts_per_rev=1000, quadrature=4, gear_ratio=10.0, lead_m_per_rev=0.002)
    for q_m, counts in [(0.00123456, 24691), (0.0005, 10000), (0.009, 180000)]:  # q × 1000·4·10/0.002 = q × 2e7

        def arrived(q: float = q_m, n: int = counts) -> bool:
            drv.command(q)
            return peer.stats().last_target_counts == 100 + n

        wait_until(arrived, 1.0, f"target {q_m} m = {counts} counts")
    assert drv.sent_targets >= 3


def test_range_is_enforced_in_the_driver(make_peer, make_driver) -> None:
    peer = make_peer(initial_position_counts=40)
    drv = make_driver()
    lo, hi = drv.to_counts(0.0), drv.to_counts(0.009)
    for q in (-0.001, 0.012, 1e9, -1e9, 0.0091, 0.005):
        drv.command(q)
        time.sleep(0.005)
    wait_until(lambda: peer.stats().last_target_counts == drv.to_counts(0.005), 1.0, "the last (in-range) target")
    s = peer.stats()
    assert s.min_target_counts is not None and s.max_target_counts is not None
    assert lo <= s.min_target_counts and s.max_target_counts <= hi, (s, lo, hi)
    assert drv.clamped_commands == 5
    assert s.min_target_counts == lo and s.max_target_counts == hi  # clamped, not dropped


def test_non_finite_target_is_never_sent_and_latches_fault(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver()
    drv.command(0.002)
    wait_until(lambda: peer.stats().last_target_counts == drv.to_counts(0.002), 1.0, "a first target")
    drv.command(math.nan)
    st = drv.state()
    assert st.link is LinkState.FAULT and "non-finite" in st.fault
    time.sleep(0.05)  # the halt frame goes out
    n = peer.stats().targets_acted_on
    drv.command(0.003)  # ignored while FAULT
    time.sleep(0.05)
    s = peer.stats()
    assert s.targets_acted_on == n
    assert s.max_target_counts == drv.to_counts(0.002)  # nothing but the one real target
    drv.reset()
    assert drv.state().link is LinkState.READY, drv.state().fault


def test_hold_halts_the_drive_where_it_is(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver(max_speed_m_s=0.005)
    drv.command(0.009)  # 1.8 s away
    wait_until(lambda: peer.position_counts > drv.to_counts(0.0005), 1.0, "motion")
    drv.hold()
    assert drv.state().link is LinkState.READY

    def still() -> bool:
        a = peer.position_counts
        time.sleep(0.03)
        return peer.position_counts == a

    wait_until(still, 1.0, "the drive to stop")
    stopped_at = peer.position_counts
    assert stopped_at < drv.to_counts(0.003)
    time.sleep(0.1)
    assert peer.position_counts == stopped_at
    drv.command(0.001)  # commanding again clears the halt
    wait_until(lambda: peer.position_counts == drv.to_counts(0.001), 1.0, "motion after the hold")


class _StarvedSender:
    """Stands in for the driver's stop event: the sender thread's waits last 5 s (a loaded machine
    that does not schedule it), every other thread's are as asked; ``set()`` wakes them all."""

    def __init__(self, event: threading.Event) -> None:
        self._event = event

    def wait(self, timeout: float | None = None) -> bool:
        starved = threading.current_thread().name == "cable-tx"
        return self._event.wait(5.0 if starved else timeout)

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


@pytest.mark.parametrize("cause", ["hold", "nan"])
def test_a_halt_goes_out_at_once_even_when_the_sender_thread_is_starved(make_peer, make_driver, cause: str) -> None:
    peer = make_peer()
    drv = make_driver(max_speed_m_s=0.005)
    drv.command(0.009)  # 1.8 s away
    wait_until(lambda: peer.position_counts > drv.to_counts(0.0005), 1.0, "motion")
    drv._stop = _StarvedSender(drv._stop)  # type: ignore[assignment]
    time.sleep(0.02)  # the sender's current 1 ms wait ends; its next one lasts 5 s
    if cause == "hold":
        drv.hold()
    else:
        drv.command(math.nan)
    at = peer.position_counts
    time.sleep(0.3)  # 1.5 mm at the commanded speed if nothing halted it
    assert peer.position_counts - at < drv.to_counts(0.0002), "the halt waited for the sender thread"


# --------------------------------------------------------------------------------- faults
@pytest.mark.parametrize("supports_csp", [True, False], ids=["csp", "pp"])
def test_drive_fault_mid_move_shows_its_code_and_reset_recovers_without_a_jump(
    make_peer, make_driver, supports_csp: bool
) -> None:
    peer = make_peer(initial_position_counts=10, supports_csp=supports_csp)
    drv = make_driver(max_speed_m_s=0.005)
    drv.command(0.006)  # 1.2 s away: the fault comes mid-move
    wait_until(lambda: peer.position_counts > drv.to_counts(0.001), 1.0, "motion")
    peer.inject_fault(0x8611)  # the drive stops where it is
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and "0x8611" in s.fault and s, 1.0, "FAULT")
    assert "following error" in st.fault
    stopped_at = peer.position_counts
    assert stopped_at < drv.to_counts(0.003)
    n = peer.stats().targets_acted_on
    drv.command(0.004)  # not sent while FAULT
    time.sleep(0.05)
    assert peer.stats().targets_acted_on == n and peer.drive_state == "FAULT"
    drv.reset()
    st = drv.state()
    assert st.link is LinkState.READY, st.fault
    assert st.fault == ""
    assert peer.drive_state == "OPERATION ENABLED"
    assert drv.offset_counts == 10  # the zero survives a fault reset
    # No jump: enabling re-sent RPDO1 with the measured position, not the stale 6 mm target.
    time.sleep(0.1)
    assert peer.position_counts == stopped_at
    assert peer.stats().last_target_counts in (stopped_at, drv.to_counts(0.006))
    assert peer.stats().targets_acted_on <= n + 1
    drv.command(0.004)
    assert drv.state().link is LinkState.MOVING
    wait_until(lambda: abs(drv.state().position_m - 0.004) < 1e-7, 2.0, "motion after reset")


def test_silent_drive_is_a_fault_within_the_status_timeout_and_reset_recovers(make_peer, make_driver) -> None:
    peer = make_peer(initial_position_counts=-50)
    # The unplugged drive hears no heartbeat either: its consumer timeout (default 250 ms, about as
    # long as this silence) would quick-stop it after the reset; this test is about the status timeout.
    drv = make_driver(
        status_timeout_s=0.2, tpdo_event_timer_ms=10, master_heartbeat_ms=250, drive_heartbeat_timeout_ms=750
    )
    drv.command(0.001)
    wait_until(lambda: peer.position_counts == drv.to_counts(0.001), 1.0, "the first move")
    peer.set_silent(True)  # unplugged: the drive keeps its state
    t0 = time.monotonic()
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 2.0, "FAULT after silence")
    detected_s = time.monotonic() - t0
    # Not before the timeout (less the last event period), and within it plus scheduling slack.
    assert 0.2 - 0.015 <= detected_s <= 0.2 + SLACK_S, detected_s
    assert "no status" in st.fault
    peer.set_silent(False)
    wait_until(lambda: drv.state().age_s() < 0.05, 1.0, "status again")
    drv.reset()
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.offset_counts == -50
    drv.command(0.002)
    wait_until(
        lambda: peer.position_counts == drv.to_counts(0.002),
        1.0,
        "motion after reset",
        state=lambda: (peer.position_counts, drv.to_counts(0.002), drv.state(), drv.sent_targets, peer.stats()),
    )


def test_closed_drive_bus_is_a_fault_and_reset_without_the_drive_stays_fault(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver(connect_timeout_s=0.3, sdo_timeout_s=0.1, status_timeout_s=0.2)
    peer.stop()  # the drive leaves the bus
    t0 = time.monotonic()
    wait_until(lambda: drv.state().link is LinkState.FAULT, 2.0, "FAULT after the drive left")
    assert time.monotonic() - t0 <= 0.2 + SLACK_S
    t0 = time.monotonic()
    drv.reset()
    assert time.monotonic() - t0 < 2.0
    st = drv.state()
    assert st.link is LinkState.FAULT and "connect failed" in st.fault


def test_restarted_drive_loses_the_current_zero_until_connect(make_peer, make_driver) -> None:
    first = make_peer(initial_position_counts=300)
    drv = make_driver()
    first.stop()
    wait_until(lambda: drv.state().link is LinkState.FAULT, 1.0, "FAULT")
    make_peer(initial_position_counts=999)  # power-cycled: a new counter
    drv.reset()
    st = drv.state()
    assert st.link is LinkState.FAULT and "zero taken at enable is lost" in st.fault
    drv.connect()  # the operator straightened the snake: zero again
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert drv.offset_counts == 999


# ------------------------------------------------------- e-stop and the workstation's heartbeat
def test_connect_makes_the_drive_watch_the_workstation_heartbeat(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver(master_node_id=100, master_heartbeat_ms=50, drive_heartbeat_timeout_ms=120)
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert peer.node is not None
    assert peer.node.sdo[0x1016][1].raw == (100 << 16) | 120  # consumer heartbeat: node 100, 120 ms
    assert peer.node.sdo[0x6007].raw == 3  # abort connection option: quick stop
    sent = drv.heartbeats_sent
    time.sleep(0.5)
    assert 0.5 / 0.05 - 4 <= drv.heartbeats_sent - sent <= 0.5 / 0.05 + 1  # every 50 ms
    assert stays_false(lambda: peer.heartbeat_events, 0.3)  # a living workstation is never missed


def test_a_missed_heartbeat_quick_stops_the_drive_and_the_driver_says_why(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver(max_speed_m_s=0.005, master_heartbeat_ms=50, drive_heartbeat_timeout_ms=150)
    drv.command(0.009)  # 1.8 s away
    wait_until(lambda: peer.position_counts > drv.to_counts(0.0005), 1.0, "motion")
    drv._hb_stop.set()  # the heartbeat thread stops, as in a frozen process (the rest of this one goes on)
    t0 = time.monotonic()
    wait_until(lambda: peer.drive_state == "QUICK STOP ACTIVE", 1.0, "the drive's quick stop")
    assert time.monotonic() - t0 <= 0.15 + SLACK_S
    stopped_at = peer.position_counts
    assert stopped_at < drv.to_counts(0.005)  # stopped mid-move
    st = wait_until(lambda: (s := drv.state()).link is LinkState.FAULT and s, 1.0, "the driver's FAULT")
    assert "QUICK STOP ACTIVE" in st.fault and "missed the workstation's heartbeat" in st.fault, st.fault
    drv.command(0.009)
    drv.hold()  # nothing the loop does takes the drive out of its stop
    assert stays_false(lambda: peer.drive_state != "QUICK STOP ACTIVE" or peer.position_counts != stopped_at, 0.2)
    assert drv._network is not None
    drv._start_heartbeat_producer(drv._network)  # the process runs again
    drv.reset()
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert peer.drive_state == "OPERATION ENABLED" and peer.position_counts == stopped_at  # no jump
    wait_until(lambda: (drv.command(0.006), peer.position_counts == drv.to_counts(0.006))[1], 2.0, "motion again")


def test_latch_estop_quick_stops_and_neither_hold_nor_close_undoes_it(make_peer, make_driver) -> None:
    peer = make_peer()
    drv = make_driver(max_speed_m_s=0.005)
    drv.command(0.009)  # 1.8 s away
    wait_until(lambda: peer.position_counts > drv.to_counts(0.0005), 1.0, "motion")
    what = drv.latch_estop()
    drv.hold()  # the loop holds in the same period: its halt must not replace the quick stop
    assert what == "drive quick stop (controlword 0x0002)"
    st = drv.state()
    assert st.link is LinkState.FAULT and st.fault == "e-stop latched robot-side: drive quick stop"
    wait_until(lambda: peer.drive_state == "QUICK STOP ACTIVE", 0.5, "the drive's quick stop")
    stopped_at = peer.position_counts
    assert stopped_at < drv.to_counts(0.005)
    n = peer.stats().targets_acted_on
    drv.command(0.002)  # a target and a halt go nowhere
    drv.hold()
    assert stays_false(lambda: peer.drive_state != "QUICK STOP ACTIVE", 0.2)
    assert peer.stats().targets_acted_on == n and peer.position_counts == stopped_at
    drv.reset()  # the operator's reset: enabled again where it stopped
    assert drv.state().link is LinkState.READY, drv.state().fault
    assert peer.drive_state == "OPERATION ENABLED" and peer.position_counts == stopped_at
    wait_until(lambda: (drv.command(0.002), peer.position_counts == drv.to_counts(0.002))[1], 2.0, "motion again")
    drv.latch_estop()
    wait_until(lambda: peer.drive_state == "QUICK STOP ACTIVE", 0.5, "the second quick stop")
    drv.close()  # a close after an e-stop leaves the drive stopped
    assert stays_false(lambda: peer.drive_state != "QUICK STOP ACTIVE", 0.2)
    assert peer.stats().quick_stops == 2


def test_close_switches_the_consumer_heartbeat_off(make_peer, make_driver) -> None:
    """A deliberate close is no lost workstation: the drive stays enabled, holding position."""
    peer = make_peer()
    drv = make_driver(master_heartbeat_ms=50, drive_heartbeat_timeout_ms=120)
    wait_until(lambda: (drv.command(0.001), peer.position_counts == drv.to_counts(0.001))[1], 1.0, "1 mm")
    drv.close()
    assert peer.node is not None and peer.node.sdo[0x1016][1].raw == 0
    assert stays_false(lambda: peer.drive_state != "OPERATION ENABLED", 0.4)
    assert peer.heartbeat_events == 0
