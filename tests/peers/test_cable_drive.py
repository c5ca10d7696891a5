"""The cable peer's drive model without a bus: CiA 402 state machine, position modes, homing, speed limit."""

from __future__ import annotations

import time

import pytest

from workstation.hardware import cia402 as c
from workstation.peers.cable_drive import DriveModel

LO, HI = -1000, 1000  # software position limits 0x607D [counts]


def _model(initial: int = 0, homing_method: int = 37, **params: int) -> DriveModel:
    od = {
        (c.SOFTWARE_POSITION_LIMIT, 1): LO,
        (c.SOFTWARE_POSITION_LIMIT, 2): HI,
        (c.MAX_PROFILE_VELOCITY, 0): params.get("vmax", 10_000),
        (c.PROFILE_VELOCITY, 0): params.get("vp", 0),
        (c.HOMING_METHOD, 0): homing_method,
        (c.HOME_OFFSET, 0): params.get("home_offset", 0),
    }
    return DriveModel(lambda index, sub: od[(index, sub)], initial, homing_duration_s=0.0)


def _enabled(mode: int, initial: int = 0, **kw: int) -> DriveModel:
    m = _model(initial, **kw)
    m.set_mode(mode)
    for cw in (c.CMD_SHUTDOWN, c.CMD_SWITCH_ON, c.CMD_ENABLE_OPERATION):
        m.controlword(cw)
    assert m.state == "OPERATION ENABLED"
    return m


def test_every_controlword_encodes_exactly_one_command() -> None:
    for cw in range(0x10000):
        matches = [name for name, (mask, value) in c.COMMAND_MASKS.items() if cw & mask == value]
        assert matches == [c.command_name(cw)]


def test_the_state_machine_walks_to_operation_enabled_and_the_statusword_says_so() -> None:
    m = _model()
    assert c.state_name(m.statusword()) == "SWITCH ON DISABLED"
    for cw, state in [
        (c.CMD_SHUTDOWN, "READY TO SWITCH ON"),
        (c.CMD_SWITCH_ON, "SWITCHED ON"),
        (c.CMD_ENABLE_OPERATION, "OPERATION ENABLED"),
        (c.CMD_SWITCH_ON, "SWITCHED ON"),  # disable operation
        (c.CMD_ENABLE_OPERATION, "OPERATION ENABLED"),
        (c.CW_ENABLE_VOLTAGE, "QUICK STOP ACTIVE"),
        (c.CMD_DISABLE_VOLTAGE, "SWITCH ON DISABLED"),
    ]:
        m.controlword(cw)
        assert m.state == state
        assert c.state_name(m.statusword()) == state
        assert m.statusword() & c.SW_REMOTE


def test_a_fault_clears_only_on_a_rising_edge_of_the_fault_reset_bit() -> None:
    m = _enabled(c.MODE_CYCLIC_SYNC_POSITION)
    m.controlword(c.CMD_FAULT_RESET)  # bit 7 already high when the fault comes: no edge afterwards
    m.fault(0x8611)
    assert m.state == "FAULT" and m.error_code == 0x8611
    m.controlword(c.CMD_FAULT_RESET)
    assert m.state == "FAULT"
    m.controlword(c.CMD_DISABLE_VOLTAGE)
    m.controlword(c.CMD_FAULT_RESET)
    assert m.state == "SWITCH ON DISABLED" and m.error_code == 0


def test_profile_position_latches_on_the_rising_edge_of_bit_4_and_clamps_to_the_limits() -> None:
    m = _enabled(c.MODE_PROFILE_POSITION)
    m.set_target(500)
    assert m.stats().targets_acted_on == 0  # not latched yet
    go = c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY
    m.controlword(go | c.CW_NEW_SETPOINT)
    m.controlword(go | c.CW_NEW_SETPOINT)  # no new edge: nothing new
    assert m.stats().targets_acted_on == 1 and m.statusword() & c.SW_SETPOINT_ACK
    m.set_target(5000)
    m.controlword(go)
    m.controlword(go | c.CW_NEW_SETPOINT)
    s = m.stats()
    assert (s.targets_acted_on, s.last_target_counts, s.max_target_counts) == (2, 5000, 5000)  # as received
    m.move(time.monotonic(), 1.0)
    assert m.position == HI  # clamped by 0x607D


def test_cyclic_synchronous_targets_apply_on_arrival_unless_halted() -> None:
    m = _enabled(c.MODE_CYCLIC_SYNC_POSITION)
    m.set_target(300)
    assert m.stats().last_target_counts == 300
    m.controlword(c.CMD_ENABLE_OPERATION | c.CW_HALT)
    m.set_target(-300)
    assert m.stats().targets_acted_on == 1
    m.move(time.monotonic(), 1.0)
    assert m.position == 0.0 and m.statusword() & c.SW_TARGET_REACHED  # halted where it was


@pytest.mark.parametrize(("mode", "speed"), [(c.MODE_PROFILE_POSITION, 100), (c.MODE_CYCLIC_SYNC_POSITION, 400)])
def test_the_model_follows_at_the_speed_limit(mode: int, speed: int) -> None:
    m = _enabled(mode, vmax=400, vp=100)  # profile position: min(0x6081, 0x607F); CSP: 0x607F
    m.set_target(900, defer_csp=mode == c.MODE_PROFILE_POSITION)
    m.controlword(c.CMD_ENABLE_OPERATION | c.CW_NEW_SETPOINT)
    m.move(time.monotonic(), 0.5)
    assert m.position == pytest.approx(0.5 * speed)
    assert m.speed == pytest.approx(speed) and m.stats().max_speed_counts_s == pytest.approx(speed)


def test_homing_37_makes_the_home_offset_the_position() -> None:
    m = _enabled(c.MODE_HOMING, initial=700, home_offset=0)
    m.controlword(c.CMD_ENABLE_OPERATION | c.CW_NEW_SETPOINT)
    m.move(time.monotonic() + 1.0, 0.001)
    done = c.SW_SETPOINT_ACK | c.SW_TARGET_REACHED
    assert m.position == 0.0 and m.statusword() & done == done


def test_an_unmodelled_homing_method_is_a_homing_error() -> None:
    m = _enabled(c.MODE_HOMING, homing_method=17)
    m.controlword(c.CMD_ENABLE_OPERATION | c.CW_NEW_SETPOINT)
    assert m.statusword() & c.SW_FOLLOWING_ERROR
