"""The hardware configuration file of ``workstation serve --hardware CONFIG.toml``.

Two tables, one per device; every key is a field of the driver's own config dataclass
(``UrArmConfig``, ``CableConfig``), checked there::

    [arm]                      # UR5 over ur_rtde
    host = "192.168.1.10"
    lookahead_time_s = 0.1
    gain = 300

    [cable]                    # the cable motor over CANopen (CiA 402)
    interface = "socketcan"
    channel = "can0"
    node_id = 1
    encoder_counts_per_rev = 512   # these four scale every cable limit: required
    quadrature = 4
    gear_ratio = 24
    lead_m_per_rev = 0.0005        # measured: cable travel per gearbox output revolution [m]

The arm's servo period is the control loop's (``serve --rate``), so ``[arm]`` has no ``rate_hz``.
Errors are one line naming the file, the table and the key, with "did you mean" for misspellings.
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from workstation.hardware.cable_config import CableConfig
from workstation.hardware.ur_arm_config import UrArmConfig


class ConfigError(ValueError):
    """A configuration file the workstation cannot use; the message says where and why."""


@dataclass(frozen=True, slots=True)
class HardwareConfig:
    """Both devices' settings (picklable: handed to the control process)."""

    arm: UrArmConfig
    cable: CableConfig


#: Keys of earlier versions, and what replaced them (a one-line error says so).
_RENAMED = {"arm": {"stale_periods": "use lost_after_s [s] (the stream is judged by time, not periods)"}}


def _build(cls: type, table: str, values: Any, where: str, fixed: dict[str, Any]) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"{where}: [{table}] must be a table")
    names = [f.name for f in dataclasses.fields(cls)]
    for key in values:
        if key in fixed:
            raise ConfigError(f"{where}: [{table}] {key} is set by the workstation (serve --rate), not the file")
        if key not in names and key in _RENAMED.get(table, {}):
            raise ConfigError(f"{where}: [{table}] {key!r} is gone: {_RENAMED[table][key]}")
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f"; known keys: {', '.join(names)}"
            raise ConfigError(f"{where}: [{table}] unknown key {key!r}{hint}")
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and f.name not in values and f.name not in fixed:
            what = f.metadata.get("help", "")
            raise ConfigError(
                f"{where}: [{table}] missing key {f.name!r}" + (f" ({what}; required, no default)" if what else "")
            )
    try:
        return cls(**values, **fixed)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: [{table}] {exc}") from None


def load_hardware_config(path: str | Path, rate_hz: float) -> HardwareConfig:
    """Read and check ``path`` for a control loop at ``rate_hz`` [Hz]; ``ConfigError`` if unusable."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read it ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    for key in data:
        if key not in ("arm", "cable"):
            close = difflib.get_close_matches(key, ["arm", "cable"], n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise ConfigError(f"{p}: unknown table or key {key!r}{hint}; expected [arm] and [cable]")
    for table in ("arm", "cable"):
        if table not in data:
            raise ConfigError(f"{p}: missing the [{table}] table")
    arm = _build(UrArmConfig, "arm", data["arm"], str(p), {"rate_hz": float(rate_hz)})
    cable = _build(CableConfig, "cable", data["cable"], str(p), {})
    return HardwareConfig(arm, cable)
