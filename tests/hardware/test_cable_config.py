"""The cable drive's settings: the scaling from metres to counts and the checks on construction."""

from __future__ import annotations

import math

import pytest

from tests.hardware.cable_peer_process import SCALING
from workstation.hardware.cable_config import LIMITS, CableConfig


def _cfg(**kw: object) -> CableConfig:
    return CableConfig(**{**SCALING, **kw})  # type: ignore[arg-type]


def test_counts_per_m_is_counts_times_quadrature_times_gear_over_lead() -> None:
    assert _cfg().counts_per_m == pytest.approx(512 * 4 * 24 / 0.001)
    cfg = CableConfig(encoder_counts_per_rev=1000, quadrature=4, gear_ratio=10.0, lead_m_per_rev=0.002)
    assert cfg.counts_per_m == pytest.approx(1000 * 4 * 10 / 0.002)
    assert cfg.drive_velocity(0.001) == 20_000  # counts/s
    rpm = CableConfig(
        encoder_counts_per_rev=1000, quadrature=4, gear_ratio=10.0, lead_m_per_rev=0.002, velocity_unit="rpm"
    )
    assert rpm.drive_velocity(0.001) == 300  # 0.5 output rev/s × 10 × 60 s = motor rpm


@pytest.mark.parametrize("field", sorted(SCALING))
def test_every_scaling_factor_is_required(field: str) -> None:
    """They scale the clamp, the drive's software limits and its profile: no default can be right."""
    with pytest.raises(TypeError, match=field):
        CableConfig(**{k: v for k, v in SCALING.items() if k != field})  # type: ignore[arg-type]


@pytest.mark.parametrize(("field", "upper"), [(k, v[0]) for k, v in LIMITS.items()])
def test_limits_and_timeouts_have_an_upper_bound(field: str, upper: float) -> None:
    with pytest.raises(ValueError, match=rf"CableConfig\.{field} must be ≤ {upper:g}"):
        _cfg(**{field: upper * 1.01})
    _cfg(**{field: upper})  # the bound itself is allowed


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("interface", "can-over-carrier-pigeon"),
        ("channel", ""),
        ("node_id", 0),
        ("node_id", 128),
        ("encoder_counts_per_rev", 0),
        ("quadrature", -4),
        ("gear_ratio", 0.0),
        ("lead_m_per_rev", -0.001),
        ("lead_m_per_rev", math.nan),
        ("lead_m_per_rev", "1 mm"),
        ("max_position_m", 0.0),
        ("max_speed_m_s", math.inf),
        ("position_mode", "velocity"),
        ("zero", "guess"),
        ("homing_method", 300),
        ("tpdo_event_timer_ms", 0),
        ("status_timeout_s", 0.01),  # not above the 20 ms event timer
        ("heartbeat_timeout_s", 0.05),  # not above the 100 ms heartbeat
        ("velocity_unit", "furlongs"),
        ("port", 70000),
        ("master_node_id", 1),  # the drive's own id
        ("master_node_id", 0),
        ("master_heartbeat_ms", 5),
        ("master_heartbeat_ms", 1000),
        ("drive_heartbeat_timeout_ms", 100),  # not above one 100 ms period
        ("drive_heartbeat_timeout_ms", 301),  # more than 3 periods
    ],
)
def test_bad_config_raises_value_error_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"CableConfig\.{field}\b"):
        _cfg(**{field: value})


def test_socketcand_needs_host_and_port() -> None:
    with pytest.raises(ValueError, match=r"CableConfig\.host"):
        _cfg(interface="socketcand", channel="can0")
    with pytest.raises(ValueError, match=r"CableConfig\.port"):
        _cfg(interface="socketcand", channel="can0", host="10.0.0.5")
    assert _cfg(interface="socketcand", channel="can0", host="10.0.0.5", port=29536).bus_kwargs() == {
        "interface": "socketcand",
        "channel": "can0",
        "host": "10.0.0.5",
        "port": 29536,
    }
