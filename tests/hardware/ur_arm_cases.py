"""The ur_rtde arm driver against the UR peer over real loopback sockets, and its pure parts.

Every peer is a subprocess on its own 127.0.51.N (``tests/peers/ur_process.py``). Timing bounds are in control
periods; waits are bounded polls, never sleeps standing in for an assertion.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.support.wait import stays_false, wait_until
from workstation.hardware.base import ArmState, LinkState
from workstation.hardware.ur_arm import CLOSE_TIMEOUT_S, UrRtdeArm, enable_refusal
from workstation.hardware.ur_arm_config import UrArmConfig

# The tests run on shared, often overloaded machines, where a normal-priority thread can stall
# for many control periods. So: ur_rtde's receive threads under SCHED_FIFO where permitted, and
# the tests that are not about timing use a tolerant staleness bound and a slow robot watchdog,
# so that what they check is not masked by the machine's stalls. The timing tests (peer killed,
# silent peer, watchdog) set the bounds they check explicitly.
TOLERANT: dict[str, Any] = {"rt_priority": 10, "lost_after_s": 0.1, "watchdog_min_hz": 2.0}
Q0 = (0.1, -1.4, 1.3, -1.2, -1.5, 0.2)
Q0_ARG = ",".join(map(str, Q0))


def stream(arm: UrRtdeArm, targets: np.ndarray, period_s: float) -> list[float]:
    """Send each row of ``targets`` (shape (N, 6)) one period apart; the send times [s, monotonic].

    After a stall of this thread it carries on from now instead of sending the missed rows in a
    burst (a burst makes the targets jump faster than the peer's joint speed limit).
    """
    sent = []
    next_t = time.monotonic()
    for q in targets:
        sent.append(time.monotonic())
        arm.command(q)
        arm.state()
        next_t = max(next_t + period_s, time.monotonic() + 0.5 * period_s)
        time.sleep(max(0.0, next_t - time.monotonic()))
    return sent


def sine_targets(q0: np.ndarray, n: int, period_s: float, amp: float = 0.05, hz: float = 1.0) -> np.ndarray:
    """Joint targets (N, 6) [rad]: q0 plus a sine of ``amp`` [rad] at ``hz`` on every joint, starting at q0."""
    t = np.arange(n) * period_s
    return q0[None, :] + amp * np.sin(2 * math.pi * hz * t)[:, None] * np.linspace(1.0, 0.5, 6)[None, :]


@pytest.fixture
def arms() -> Any:
    """A factory for drivers; each is closed at teardown."""
    made: list[UrRtdeArm] = []

    def make(host: str, **kw: Any) -> UrRtdeArm:
        arm = UrRtdeArm(UrArmConfig(host=host, **{**TOLERANT, **kw}))
        made.append(arm)
        return arm

    yield make
    for arm in made:
        arm.close()


# ---- pure: config and enable_refusal ----------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("host", ""),
        ("rate_hz", 250),
        ("lookahead_time_s", 0.01),
        ("lookahead_time_s", 0.25),
        ("gain", 50),
        ("gain", 3000),
        ("watchdog_min_hz", 0.0),
        ("watchdog_min_hz", 1000.0),
        ("lost_after_s", 0.0),
        ("lost_after_s", 0.004),  # 2 periods at 500 Hz: every late package would be a fault
        ("lost_after_s", math.nan),
        ("lost_after_s", True),
        ("connect_timeout_s", 0.0),
        ("connect_timeout_s", math.inf),
        ("q_tolerance_rad", -0.1),
        ("q_tolerance_rad", math.nan),
        ("q_tolerance_rad", 0.06),  # above the physical bound: the first-target guard would be off
        ("lost_after_s", 0.11),  # above the physical bound: the arm would move unseen for too long
        ("watchdog_min_hz", 1.0),  # 1 s without input before the robot stops
        ("connect_timeout_s", 120.0),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: Any) -> None:
    kw: dict[str, Any] = {"host": "127.0.0.1", field: value}
    with pytest.raises(ValueError, match=field):
        UrArmConfig(**kw)


def test_config_defaults_are_valid() -> None:
    cfg = UrArmConfig(host="127.0.0.1")
    assert cfg.period_s == pytest.approx(0.002)
    assert cfg.lookahead_time_s == 0.1 and cfg.gain == 300 and cfg.lost_after_s == 0.05
    assert UrArmConfig(host="h", rate_hz=125).period_s == pytest.approx(0.008)


def _state(**kw: Any) -> ArmState:
    base: dict[str, Any] = {
        "q_rad": np.array(Q0),
        "stamp_s": 0.0,
        "link": LinkState.READY,
        "robot_mode": "running",
        "safety_mode": "normal",
    }
    base.update(kw)
    return ArmState(**base)


def test_enable_refusal_none_when_ready_and_matching() -> None:
    assert enable_refusal(_state(), np.array(Q0) + 0.004, 0.005) is None
    assert enable_refusal(_state(link=LinkState.MOVING), np.array(Q0), 0.005) is None


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"link": LinkState.DISCONNECTED}, "not connected"),
        ({"link": LinkState.CONNECTING}, "not connected"),
        ({"link": LinkState.FAULT, "fault": "link to the robot lost"}, "link to the robot lost"),
        ({"robot_mode": "idle"}, "robot not running (robot mode idle)"),
        ({"safety_mode": "protective_stop"}, "protective stop"),
        ({"safety_mode": "reduced"}, "reduced"),
    ],
)
def test_enable_refusal_reasons(kw: dict[str, Any], needle: str) -> None:
    reason = enable_refusal(_state(**kw), np.array(Q0), 0.01)
    assert reason is not None and needle in reason


def test_enable_refusal_names_the_joint_and_the_error() -> None:
    q_model = np.array(Q0)
    q_model[3] += 0.05
    reason = enable_refusal(_state(), q_model, 0.01)
    assert reason is not None
    assert "joint 3" in reason and "0.0500 rad" in reason
    assert enable_refusal(_state(), np.full(6, np.nan), 0.01) == "joint angles are not finite"
    assert "shape" in (enable_refusal(_state(), np.zeros(5), 0.01) or "")


# ---- against the peer ---------------------------------------------------------------------------


def test_connect_reads_the_peers_initial_q(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    s = arm.state()
    now = time.monotonic()
    assert s.link == LinkState.READY, s.fault
    assert 0 <= s.age_s(now) < 2 * arm.config.period_s
    np.testing.assert_array_equal(s.q_rad, np.array(Q0))
    assert (s.robot_mode, s.safety_mode) == ("running", "normal")
    assert arm.controller_version.startswith("5.11.")
    assert arm.nodelay_sockets == 2  # both RTDE connections (Linux)
    assert enable_refusal(s, np.array(Q0), arm.config.q_tolerance_rad) is None
    st = peer.stats()
    assert st["scripts_uploaded"] == 1 and st["runtime_state"] == 2
    assert st["commands"].get("35") == 1  # setWatchdog


def test_servoj_stream_is_followed_within_one_period(ur_peers: Any, arms: Any, tmp_path: Path) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    targets = sine_targets(np.array(Q0), 300, period)
    stream(arm, targets, period)
    assert arm.state().link == LinkState.MOVING, (arm.state().fault, _timing(peer.stats()))
    wait_until(lambda: peer.stats()["trajectory_rows"] > 0, 1.0, "the peer's trajectory log", poll_s=0.0005)
    d = peer.dump(tmp_path / "peer.json")
    assert d["servoj_packets"] == arm.commands_sent == len(targets), _timing(d)
    assert d["servoj_unseen"] == 0  # no register write hides a servoJ from the script
    got = np.array([p["q"] for p in d["servoj"]])
    np.testing.assert_array_equal(got, targets)  # the values made it through RTDE unchanged, in order
    assert {p["dt"] for p in d["servoj"]} == {period}
    arrivals = np.array([p["t"] for p in d["servoj"]])
    rows = [r for r in d["trajectory"] if r["seq"] >= 0]
    assert len(rows) > 0.8 * len(targets)
    for r in rows:
        # the joints are at the newest target that had arrived by this tick ...
        newest = int(np.searchsorted(arrivals, r["t"], side="right")) - 1
        assert r["seq"] == newest
        np.testing.assert_allclose(r["q"], targets[r["seq"]], atol=1e-12)
    # ... so each target is reached at the first tick after it arrives: within one tick period
    ticks = np.array([r["t"] for r in rows])
    tick_gaps = np.diff(ticks)
    assert np.median(tick_gaps) == pytest.approx(period, rel=0.1)


def test_robot_watchdog_stops_the_arm_when_the_driver_goes_quiet(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host, watchdog_min_hz=2.0)  # 500 ms
    arm.connect()
    # idle but connected: the driver's keep-alive holds the watchdog off for many watchdog periods
    t_idle = time.monotonic()
    while time.monotonic() - t_idle < 1.2:
        assert arm.state().link == LinkState.READY, arm.state().fault
        time.sleep(0.01)
    assert peer.stats()["watchdog_stops"] == []
    period = arm.config.period_s
    stream(arm, sine_targets(np.array(Q0), 100, period), period)
    t_quiet = time.monotonic()  # the loop stalls while MOVING: no command, no kick
    wait_until(
        lambda: peer.stats()["watchdog_stops"] != [], 2.0, "the peer's watchdog to stop the program", poll_s=0.01
    )
    st = peer.stats()
    stop = st["watchdog_stops"][0]
    assert stop["quiet_s"] >= 1 / 2.0
    assert stop["t"] - t_quiet < 1 / 2.0 + 0.2  # fired about one watchdog period after the last input
    assert st["runtime_state"] == 1 and not st["servoing"]
    q_stopped = st["q"]
    wait_until(lambda: arm.state().link == LinkState.FAULT, 1.0, "the arm link fault", poll_s=0.0005)
    assert "control script not running" in arm.state().fault
    arm.command(np.array(q_stopped))  # ignored while FAULT
    assert peer.stats()["q"] == q_stopped  # the arm stays halted
    arm.reset()  # restarts the control script
    s = arm.state()
    assert s.link == LinkState.READY, s.fault
    assert peer.stats()["scripts_uploaded"] == 2


def test_peer_killed_mid_motion_is_noticed_within_two_periods(ur_peers: Any, arms: Any) -> None:
    """Killed peer → the kernel closes its sockets → FAULT for every state() from 2 periods on.

    Checked per call rather than by the first detection time, so a stall of the test thread
    itself cannot fail or pass it: every state() that *starts* ≥ 2 periods after the kill must be
    FAULT. The staleness bound is the tolerant one here (this is the closed-connection path; the
    silent-peer test below covers staleness at 2 periods).
    """
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    stream(arm, sine_targets(np.array(Q0), 100, period), period)
    assert arm.state().link == LinkState.MOVING, (arm.state().fault, _timing(peer.stats()))
    peer.kill()  # returns once the process is reaped: no package can arrive after t_kill
    t_kill = time.monotonic()
    calls: list[tuple[float, ArmState]] = []
    while time.monotonic() - t_kill < 20 * period:
        t_call = time.monotonic()
        calls.append((t_call, arm.state()))
        arm.command(np.array(Q0))  # the loop keeps going; must not block
        time.sleep(0.0002)
    late = [(t - t_kill, s) for t, s in calls if t >= t_kill + 2 * period]
    assert len(late) > 10
    assert all(s.link == LinkState.FAULT for _, s in late), [(dt, s.link) for dt, s in late if s.link != "fault"]
    first = next(t for t, s in calls if s.link == LinkState.FAULT)
    print(f"peer killed: first FAULT {(first - t_kill) * 1e3:.2f} ms after the kill (period {period * 1e3:g} ms)")
    s = arm.state()
    assert s.stamp_s <= t_kill + 1e-3  # an estimate of the last arrival, good to µs
    assert "link to the robot lost" in s.fault, s.fault
    reason = enable_refusal(s, s.q_rad, 0.01)
    assert reason is not None and reason.startswith("arm fault")


def test_a_late_stream_is_counted_and_a_silent_one_is_lost(ur_peers: Any, arms: Any) -> None:
    """Late vs lost, judged by time: the peer paused (SIGSTOP keeps its sockets open, as a pulled
    cable would) for 40 ms is *late* (counted, the largest gap shown, no fault); paused beyond
    ``lost_after_s`` it is *lost* (FAULT) as soon as the bound has passed."""
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host, lost_after_s=0.1)
    arm.connect()
    # precondition, not the check: on a loaded test machine a 100 ms gap can occur on its own
    for _ in range(5):
        if arm.state().link == LinkState.READY:
            break
        arm.reset()
    assert arm.state().link == LinkState.READY, arm.state().fault
    late0 = arm.state().late

    def pause(seconds: float) -> None:
        peer.proc.send_signal(signal.SIGSTOP)
        try:
            wait_until(lambda: _proc_state(peer.proc.pid) == "T", 2.0, "the peer stopped (SIGSTOP)", poll_s=0.0005)
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                arm.state()
        finally:
            peer.proc.send_signal(signal.SIGCONT)

    # 40 ms (< lost_after_s): a receiver running behind on a loaded machine reads the packages
    # already queued during the first part of the pause, so only half of it must show as the gap.
    pause(0.04)
    wait_until(lambda: arm.state().age_s() < 0.01, 5.0, "the stream back", state=lambda: arm.state())
    s = arm.state()
    assert s.link == LinkState.READY, s.fault  # late is no fault
    assert s.late > late0 and s.gap_max_s >= 0.02, (s.late, s.gap_max_s)
    peer.proc.send_signal(signal.SIGSTOP)  # now for good: lost
    try:
        wait_until(lambda: _proc_state(peer.proc.pid) == "T", 2.0, "the peer stopped (SIGSTOP)", poll_s=0.0005)
        arm.state()  # take in whatever was in flight (loopback: already delivered)
        last = arm.state().stamp_s  # estimated arrival of the last package [s]
        while time.monotonic() < last + arm.config.lost_after_s - 0.005:
            assert arm.state().link == LinkState.READY, arm.state().fault  # silent, not yet lost
        while time.monotonic() < last + arm.config.lost_after_s + 1e-4:
            pass
        s = arm.state()
        assert s.link == LinkState.FAULT, s
        # ur_rtde may itself give up on the silent socket first; either way the link is down
        assert ("no data from the robot" in s.fault) or ("link to the robot lost" in s.fault), s
    finally:
        peer.proc.send_signal(signal.SIGCONT)


def _timing(stats: dict[str, Any]) -> dict[str, Any]:
    """The peer's timing counters, for failure messages."""
    keys = ("late_ticks", "max_tick_late_s", "gaps", "max_interarrival_s", "watchdog_stops", "runtime_state")
    return {k: stats[k] for k in keys}


def _proc_state(pid: int) -> str:
    """The one-letter state of a process (/proc/PID/stat), "" if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


def test_protective_stop_shows_refuses_and_is_resumable(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    targets = sine_targets(np.array(Q0), 100, period)
    stream(arm, targets, period)
    assert peer.dashboard("peer protective stop") == "peer: protective stop"
    wait_until(lambda: arm.state().link == LinkState.FAULT, 1.0, "the arm link fault", poll_s=0.0005)
    s = arm.state()
    assert s.safety_mode == "protective_stop"
    assert "protective stop" in s.fault
    reason = enable_refusal(s, s.q_rad, 0.01)
    assert reason is not None and "protective stop" in reason
    sent = peer.stats()["servoj_packets"]
    for q in targets[-5:]:
        arm.command(q)  # not sent while FAULT
    q_stopped = peer.stats()["q"]
    assert peer.stats()["servoj_packets"] == sent
    # the operator resumes: reset unlocks the stop and restarts the control script
    arm.reset()
    s = arm.state()
    assert s.link == LinkState.READY, s.fault
    assert s.safety_mode == "normal"
    assert enable_refusal(s, s.q_rad, 0.01) is None
    np.testing.assert_allclose(s.q_rad, q_stopped)
    back = sine_targets(np.asarray(s.q_rad), 50, period, amp=0.01)
    stream(arm, back, period)
    wait_until(lambda: np.allclose(peer.stats()["q"], back[-1]), 1.0, "the peer at the last target", poll_s=0.0005)
    assert peer.stats()["servoj_packets"] == sent + len(back)


def test_latch_estop_puts_the_robot_into_a_protective_stop_until_reset(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    targets = sine_targets(np.array(Q0), 100, period)
    stream(arm, targets, period)
    t0 = time.monotonic()
    assert arm.latch_estop() == "UR protective stop"
    assert time.monotonic() - t0 < 0.05  # about a controller cycle, on the loop's thread
    s = arm.state()
    assert s.link == LinkState.FAULT and s.fault == "e-stop latched robot-side: UR protective stop"
    stats = peer.stats()
    assert stats["safety_mode"] == 3 and stats["protective_stops"] == 1  # on the robot: its safety system
    assert stats["runtime_state"] == 1  # the control script stopped with it
    sent, q_stopped = stats["servoj_packets"], stats["q"]
    for q in targets[-5:]:
        arm.command(q)  # nothing goes out while latched
    arm.hold()
    assert peer.stats()["servoj_packets"] == sent
    wait_until(lambda: arm.state().safety_mode == "protective_stop", 1.0, "the stop in the RTDE stream")
    arm.reset()  # the operator's reset: unlock (the real controller: 5 s after the stop), script again
    s = arm.state()
    assert s.link == LinkState.READY and s.safety_mode == "normal", s.fault
    np.testing.assert_allclose(s.q_rad, q_stopped)
    back = sine_targets(np.asarray(s.q_rad), 50, period, amp=0.01)
    stream(arm, back, period)
    wait_until(lambda: np.allclose(peer.stats()["q"], back[-1]), 1.0, "the peer at the last target", poll_s=0.0005)


def test_latch_estop_stops_the_program_by_dashboard_when_the_script_is_not_running(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    assert peer.dashboard("stop") == "Stopped"  # the control script stops (e.g. someone on the pendant)
    wait_until(lambda: arm.state().link == LinkState.FAULT, 1.0, "the arm link fault", poll_s=0.0005)
    assert arm.latch_estop() == "UR program stopped (dashboard stop)"
    assert peer.stats()["commands"].get("31") is None  # no protective stop: no script to run it
    arm.reset()
    assert arm.state().link == LinkState.READY, arm.state().fault


def test_latch_estop_on_a_lost_link_says_nothing_was_latched(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    peer.kill()
    wait_until(lambda: arm.state().link == LinkState.FAULT, 1.0, "the arm link fault", poll_s=0.0005)
    assert arm.latch_estop().startswith("nothing latched (link to the robot lost")


def test_reset_after_the_peer_restarts_reconnects(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host, connect_timeout_s=1.0)
    arm.connect()
    assert arm.state().link == LinkState.READY
    peer.kill()
    wait_until(lambda: arm.state().link == LinkState.FAULT, 1.0, "the arm link fault", poll_s=0.0005)
    arm.reset()  # nobody there yet: stays FAULT, saying so
    s = arm.state()
    assert s.link == LinkState.FAULT and "cannot reach" in s.fault
    q1 = np.array(Q0) + 0.05
    peer2 = ur_peers("--q0", ",".join(map(str, q1)), host=peer.host)
    arm.reset()
    s = arm.state()
    assert s.link == LinkState.READY, s.fault
    np.testing.assert_allclose(s.q_rad, q1)  # the new peer's joints, not the old ones
    period = arm.config.period_s
    stream(arm, sine_targets(q1, 20, period), period)
    assert peer2.stats()["servoj_packets"] == 20


def test_reset_after_a_silent_link_reconnects_again_and_again(ur_peers: Any, arms: Any) -> None:
    """A peer paused past ``lost_after_s`` keeps its sockets open, so ur_rtde's receive threads
    are still reading them when the driver declares the link lost. Each reset must stop those
    threads before reconnecting the same interfaces: the link is READY again and streams."""
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host, lost_after_s=0.1)
    arm.connect()
    assert arm.state().link == LinkState.READY, arm.state().fault
    period = arm.config.period_s
    for _ in range(4):
        peer.proc.send_signal(signal.SIGSTOP)
        try:
            wait_until(lambda: arm.state().link == LinkState.FAULT, 3.0, "the silent link lost", poll_s=0.001)
        finally:
            peer.proc.send_signal(signal.SIGCONT)
        for _ in range(3):  # a loaded machine may lose a fresh link once more
            arm.reset()
            if arm.state().link == LinkState.READY:
                break
        s = arm.state()
        assert s.link == LinkState.READY, s.fault
        before = peer.stats()["servoj_packets"]
        stream(arm, sine_targets(s.q_rad, 10, period), period)
        assert peer.stats()["servoj_packets"] - before == 10


def test_command_refuses_nan_and_wrong_shape_sending_nothing(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    stream(arm, sine_targets(np.array(Q0), 5, period), period)
    wait_until(lambda: peer.stats()["servoj_packets"] == 5, 1.0, "5 servoJ packets at the peer", poll_s=0.0005)
    bad = np.array(Q0)
    bad[2] = np.nan
    arm.command(bad)  # must not raise
    s = arm.state()
    assert s.link == LinkState.FAULT and "not finite" in s.fault
    arm.command(np.array(Q0))  # ignored while FAULT
    assert arm.commands_sent == 5
    arm.reset()
    assert arm.state().link == LinkState.READY
    arm.command(np.zeros(5))
    assert "shape (6,)" in arm.state().fault
    t = time.monotonic()
    assert stays_false(lambda: peer.stats()["servoj_packets"] != 5, 0.05, poll_s=0.01)
    assert time.monotonic() - t >= 0.05
    assert peer.stats()["servoj_packets"] == 5


def test_first_target_far_from_actual_q_is_refused(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    arm.command(np.zeros(6))  # the unseeded all-zero target of a naive loop
    s = arm.state()
    assert s.link == LinkState.FAULT and "joint 4" in s.fault and "seed the stream" in s.fault
    assert peer.stats()["servoj_packets"] == 0


def test_cb3_runs_at_125_hz_and_refuses_500(ur_peers: Any, arms: Any, tmp_path: Path) -> None:
    peer = ur_peers("--controller", "cb3", "--q0", Q0_ARG)
    fast = arms(peer.host, rate_hz=500)
    fast.connect()
    s = fast.state()
    assert s.link == LinkState.FAULT and "e-Series" in s.fault
    slow = arms(peer.host, rate_hz=125)
    slow.connect()
    assert slow.state().link == LinkState.READY, slow.state().fault
    stream(slow, sine_targets(np.array(Q0), 10, 0.008), 0.008)
    d = peer.dump(tmp_path / "p.json")
    assert d["rate_hz"] == 125 and {p["dt"] for p in d["servoj"]} == {0.008}


def test_connect_to_nothing_faults_quickly(arms: Any) -> None:
    arm = arms("127.0.51.254", connect_timeout_s=0.5)
    t = time.monotonic()
    arm.connect()
    s = arm.state()
    assert s.link == LinkState.FAULT and "cannot reach" in s.fault
    assert time.monotonic() - t < 2.0
    arm.command(np.array(Q0))  # safe in FAULT
    arm.hold()
    assert dataclasses.replace(s).link == LinkState.FAULT


def test_hold_stops_servoing_and_streaming_resumes(ur_peers: Any, arms: Any) -> None:
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    period = arm.config.period_s
    targets = sine_targets(np.array(Q0), 100, period)
    stream(arm, targets, period)
    arm.hold()
    assert arm.state().link == LinkState.READY, (arm.state().fault, _timing(peer.stats()))
    st = peer.stats()
    assert not st["servoing"] and st["commands"].get("16") == 1  # servoStop
    kicks = arm.keepalive_kicks
    wait_until(lambda: arm.keepalive_kicks > kicks + 10, 1.0, "ten more keep-alive kicks", poll_s=0.0005)
    assert peer.stats()["watchdog_stops"] == []
    q_held = np.asarray(arm.state().q_rad)
    np.testing.assert_allclose(q_held, peer.stats()["q"])
    # stopped at one of the last targets (servoStop may overwrite the command register before the
    # controller applied the very last servoJ — as on the real robot)
    assert np.min(np.max(np.abs(targets[-4:] - q_held), axis=1)) < 1e-12
    arm.command(q_held + 0.5)  # after hold the first target is checked against actual_q again
    assert "seed the stream" in arm.state().fault
    arm.reset()
    stream(arm, sine_targets(q_held, 20, period, amp=0.01), period)
    assert arm.state().link == LinkState.MOVING, arm.state().fault
    assert peer.stats()["servoj_packets"] == len(targets) + 20 == arm.commands_sent


def test_close_returns_when_the_controller_stopped_answering(ur_peers: Any, arms: Any) -> None:
    """A controller that stops answering on an open socket (SIGSTOP: no FIN) never acknowledges
    servoStop: close still returns (bounded by CLOSE_TIMEOUT_S) and the links are dropped."""
    peer = ur_peers("--q0", Q0_ARG)
    arm = arms(peer.host)
    arm.connect()
    assert arm.state().link == LinkState.READY, arm.state().fault
    peer.proc.send_signal(signal.SIGSTOP)
    try:
        wait_until(lambda: _proc_state(peer.proc.pid) == "T", 2.0, "the peer stopped (SIGSTOP)")
        t0 = time.monotonic()
        arm.close()
        took = time.monotonic() - t0
        assert took < CLOSE_TIMEOUT_S + 3.0, took
        assert arm.state().link == LinkState.DISCONNECTED
    finally:
        peer.proc.send_signal(signal.SIGCONT)
