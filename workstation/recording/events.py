"""Events of a run, derived from consecutive snapshots (the recorder sees only snapshots).

An event is emitted for the first snapshot of a recording (``start``) and whenever one of these
fields changes between two snapshots: ``enabled``, ``estop``, ``fault``, ``mode``, ``holder``,
``hole_index`` (a re-dock), ``path_id`` (path started / ended), ``eps_m`` or ``tip_speed_m_s``
(settings); a ``gap`` when ``seq`` jumps by more than one (the recorder fell behind). The kinds
and their levels: ``docs/recordings.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from workstation.recording.channels import LOG_ERROR, LOG_INFO, LOG_WARNING


@dataclass(frozen=True)
class Event:
    """One event: what changed at which period."""

    seq: int
    t_s: float
    kind: str
    message: str
    level: int = LOG_INFO


def derive_events(prev: Any | None, cur: Any) -> list[Event]:
    """Events between snapshot ``prev`` (None: ``cur`` is the first one) and ``cur``."""
    seq, t = int(cur.seq), float(cur.t_s)
    if prev is None:
        return [
            Event(
                seq,
                t,
                "start",
                f"recording starts: mode {cur.mode}, {'enabled' if cur.enabled else 'disabled'}, "
                f"e-stop {'latched' if cur.estop else 'clear'}, hole {cur.hole_index}, holder {cur.holder}",
            )
        ]
    out: list[Event] = []
    if cur.seq > prev.seq + 1:
        missing = cur.seq - prev.seq - 1
        out.append(Event(seq, t, "gap", f"{missing} period(s) not recorded (the recorder fell behind)", LOG_WARNING))
    if cur.enabled != prev.enabled:
        kind = "enable" if cur.enabled else "disable"
        out.append(Event(seq, t, kind, f"motion {kind}d"))
    if cur.estop != prev.estop:
        if cur.estop:
            out.append(Event(seq, t, "estop", "E-STOP latched", LOG_ERROR))
        else:
            out.append(Event(seq, t, "estop_reset", "e-stop reset"))
    f0, f1 = getattr(prev, "fault", ""), getattr(cur, "fault", "")
    if f1 != f0:
        if f1:
            out.append(Event(seq, t, "fault", f"fault: {f1}", LOG_ERROR))
        else:
            out.append(Event(seq, t, "fault_cleared", f"fault cleared (was: {f0})"))
    if cur.mode != prev.mode:
        level = LOG_WARNING if cur.mode == "hold" else LOG_INFO
        why = f" ({cur.message})" if cur.mode == "hold" and cur.message else ""
        out.append(Event(seq, t, "mode", f"mode {prev.mode} → {cur.mode}{why}", level))
    if cur.holder != prev.holder:
        out.append(Event(seq, t, "holder", f"control: {prev.holder} → {cur.holder}"))
    if cur.hole_index != prev.hole_index:
        out.append(Event(seq, t, "entry", f"docked in hole {cur.hole_index} (was {prev.hole_index})"))
    if cur.path_id != prev.path_id:
        if prev.path_id:
            out.append(Event(seq, t, "path_ended", f"path {prev.path_id} ended"))
        if cur.path_id:
            out.append(Event(seq, t, "path_started", f"path {cur.path_id} started"))
    if cur.eps_m != prev.eps_m or cur.tip_speed_m_s != prev.tip_speed_m_s:
        out.append(
            Event(
                seq,
                t,
                "settings",
                f"ε {cur.eps_m * 1e3:.3g} mm, tip speed limit {cur.tip_speed_m_s * 1e3:.3g} mm/s",
            )
        )
    return out
