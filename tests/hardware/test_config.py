"""The hardware config file: what it accepts and the one-line errors for what it does not."""

from __future__ import annotations

import subprocess
import sys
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
encoder_counts_per_rev = 512
quadrature = 4
gear_ratio = 24
lead_m_per_rev = 0.0005
"""
ROOT = Path(__file__).resolve().parents[2]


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
        (GOOD.replace("lead_m_per_rev = 0.0005", ""), r"\[cable\] missing key 'lead_m_per_rev' \(cable travel"),
        (GOOD.replace("quadrature = 4", ""), r"\[cable\] missing key 'quadrature'"),
        (GOOD.replace("gear_ratio = 24", ""), r"\[cable\] missing key 'gear_ratio'"),
        (GOOD.replace("encoder_counts_per_rev = 512", ""), r"\[cable\] missing key 'encoder_counts_per_rev'"),
        (GOOD.replace("node_id = 3", "node_id = 3\nmax_position_m = 0.02"), r"\[cable\] .*max_position_m must be ≤"),
        (GOOD.replace("gain = 500", "q_tolerance_rad = 0.5"), r"\[arm\] q_tolerance_rad must be in \(0, 0.05\]"),
        (GOOD.replace("gain = 500", "lost_after_s = 1.0"), r"\[arm\] lost_after_s must be in \(0.016, 0.1\] s"),
        (GOOD.replace("gain = 500", "stale_periods = 10"), r"\[arm\] 'stale_periods' is gone: use lost_after_s"),
        (GOOD.replace("gain = 500", "watchdog_min_hz = 0.01"), r"\[arm\] watchdog_min_hz must be in \[2"),
    ],
)
def test_bad_files_are_refused_naming_the_place(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_hardware_config(_write(tmp_path, text), 125.0)


@pytest.mark.parametrize(
    ("change", "line"),
    [
        (("lead_m_per_rev = 0.0005", ""), "[cable] missing key 'lead_m_per_rev'"),
        (("gain = 500", "lost_after_s = 1.0"), "[arm] lost_after_s must be in (0.016, 0.1] s"),
    ],
)
def test_serve_exits_2_with_one_line_naming_the_key(tmp_path: Path, change: tuple[str, str], line: str) -> None:
    cfg = _write(tmp_path, GOOD.replace(*change))
    cmd = [sys.executable, "-m", "workstation", "serve", "--hardware", str(cfg), "--api-port", "0"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: hardware config {cfg}: {line}"), r.stderr


def test_a_missing_file_says_so(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read it"):
        load_hardware_config(tmp_path / "nope.toml", 125.0)


def test_the_docker_config_loads() -> None:
    cfg = load_hardware_config(Path(__file__).resolve().parents[2] / "docker" / "hardware-ursim.toml", 500.0)
    assert cfg.arm.host == "ursim" and cfg.cable.interface == "udp_multicast"
