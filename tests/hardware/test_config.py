"""The hardware config file: what it accepts and the one-line errors for what it does not."""

from __future__ import annotations

from pathlib import Path

import pytest

from workstation.hardware.config import ConfigError, load_hardware_config

GOOD = """
[arm]
host = "192.168.1.10"
gain = 500

[cable]
interface = "socketcan"
channel = "can0"
node_id = 3
gear_ratio = 24
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "hw.toml"
    p.write_text(text)
    return p


def test_a_good_file_builds_both_driver_configs(tmp_path: Path) -> None:
    cfg = load_hardware_config(_write(tmp_path, GOOD), 500.0)
    assert cfg.arm.host == "192.168.1.10" and cfg.arm.gain == 500 and cfg.arm.rate_hz == 500.0
    assert cfg.cable.node_id == 3 and cfg.cable.channel == "can0"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD.replace("gain", "gian"), r"\[arm\] unknown key 'gian' \(did you mean 'gain'\?\)"),
        (GOOD.replace("[cable]", "[cabel]"), r"unknown table or key 'cabel' \(did you mean \[cable\]\?\)"),
        (GOOD.split("[cable]")[0], r"missing the \[cable\] table"),
        (GOOD.replace("gain = 500", "rate_hz = 125"), r"\[arm\] rate_hz is set by the workstation"),
        (GOOD.replace("gain = 500", "gain = 5"), r"\[arm\] .*gain"),
        (GOOD.replace("node_id = 3", "node_id = 300"), r"\[cable\] .*node_id"),
        ("[arm\nhost=1", r"not valid TOML"),
    ],
)
def test_bad_files_are_refused_naming_the_place(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_hardware_config(_write(tmp_path, text), 125.0)


def test_a_missing_file_says_so(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read it"):
        load_hardware_config(tmp_path / "nope.toml", 125.0)


def test_the_docker_config_loads() -> None:
    cfg = load_hardware_config(Path(__file__).resolve().parents[2] / "docker" / "hardware-ursim.toml", 500.0)
    assert cfg.arm.host == "ursim" and cfg.cable.interface == "udp_multicast"
