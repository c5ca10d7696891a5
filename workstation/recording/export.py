"""Exports: the ``frames.csv`` columns from a telemetry recording, and a self-contained replay HTML.

CSV: ``core.state.FRAME_COLUMNS``, one row per recorded period; ``target_*_m`` is the reference
handed to the controller and ``tip_error_m = |tip − reference|`` (as in a simulation's
``frames.csv``); ``shaft_s_m`` is recomputed from ``q`` with the same kinematics; ``phase`` is
``approach`` / ``track`` while a path runs, else the loop's mode. Numbers are written with
``repr``, so the export of a ``simulate --record`` run equals its ``frames.csv`` byte for byte; a
recording with ``/coverage`` appends ``coverage`` (each frame the last value written at or before it).

HTML: viser's built client with the ``.viser`` recording embedded as base64 in
``window.__VISER_EMBED_DATA__``, so it plays from disk. Details: ``docs/recordings.md``.
"""

from __future__ import annotations

import base64
import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from workstation.core import COVERAGE_COLUMN, FRAME_COLUMNS
from workstation.kinematics import RobotModel, load_default
from workstation.recording.reader import Recording, read_recording


def phase_of(state: dict[str, Any]) -> str:
    """The ``frames.csv`` phase of a ``/state`` message (module docstring)."""
    mode = state["mode"]
    if mode == "path":
        return "track" if state["path_progress"] > 0 else "approach"
    return str(mode)


def frames_columns(rec: Recording, progress: Callable[[int, int], None] | None = None) -> dict[str, list[Any]]:
    """The ``frames.csv`` columns of a recording (lists, one entry per state)."""
    robot = RobotModel(load_default())
    cols: dict[str, list[Any]] = {c: [] for c in FRAME_COLUMNS}
    n = len(rec.states)
    for i, s in enumerate(rec.states):
        q = np.asarray(s["q"], dtype=float)
        cp = robot.closest_point(robot.evaluate(q), np.asarray(s["rcm_m"], dtype=float))
        row = (
            s["t_s"],
            *s["q"],
            *s["reference_m"],
            *s["tip_m"],
            *s["model_tip_m"],
            s["tip_error_m"],
            s["rcm_distance_m"],
            cp.s,
            s["step_us"],
            s["solve_us"],
            s["status"],
            phase_of(s),
            s.get("tip_outside_lesion_m", float("nan")),  # recordings made before it have none
        )
        for c, v in zip(FRAME_COLUMNS, row, strict=True):
            cols[c].append(v)
        if progress is not None and (i % 2000 == 0 or i == n - 1):
            progress(i + 1, n)
    if rec.coverage:  # the lesion's coverage: each frame takes the last value written at or before it
        t_cov = np.array([float(c["t_s"]) for c in rec.coverage])
        frac = [float(c["fraction"]) for c in rec.coverage]
        k = np.searchsorted(t_cov, np.asarray(cols["t_s"], dtype=float), side="right") - 1
        cols[COVERAGE_COLUMN] = [frac[j] if j >= 0 else 0.0 for j in k.tolist()]
    return cols


def _fmt(v: Any) -> str:
    """As ``simulate._fmt``: floats with ``repr``, everything else with ``str``."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(cols: dict[str, list[Any]], out: str | Path) -> int:
    """Write the columns as ``frames.csv`` does; returns the number of rows."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    n = len(cols[FRAME_COLUMNS[0]])
    names = [*FRAME_COLUMNS, *(c for c in (COVERAGE_COLUMN,) if c in cols)]
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([_fmt(cols[c][i]) for c in names])
    return n


def export_csv(mcap_path: str | Path, out: str | Path, progress: Callable[[int, int], None] | None = None) -> int:
    """``frames.csv`` columns of an MCAP recording into ``out``; returns the number of rows."""
    rec = read_recording(mcap_path, topics={"/state", "/coverage"})
    return write_csv(frames_columns(rec, progress), out)


def viser_client_html() -> str:
    """The installed viser's built client (a single HTML file)."""
    import viser

    path = Path(viser.__file__).parent / "client" / "build" / "index.html"
    if not path.is_file():
        raise FileNotFoundError(f"viser's built client is missing: {path}")
    return path.read_text(encoding="utf-8")


def replay_html(viser_bytes: bytes, title: str = "SDM workstation replay", dark_mode: bool = False) -> str:
    """One self-contained HTML document that plays a ``.viser`` recording from disk."""
    client = viser_client_html()
    b64 = base64.b64encode(viser_bytes).decode("ascii")
    inject = (
        f"<script>window.__VISER_EMBED_DATA__={json.dumps(b64)};"
        f"window.__VISER_EMBED_CONFIG__={{darkMode:{'true' if dark_mode else 'false'}}};</script>"
    )
    head_end = client.index("</head>")
    html = client[:head_end] + inject + client[head_end:]
    return html.replace("<title>Viser</title>", f"<title>{_escape(title)}</title>", 1)


def export_html(viser_path: str | Path, out: str | Path, title: str | None = None) -> int:
    """Write the self-contained replay HTML of a ``.viser`` file; returns its size [bytes]."""
    data = Path(viser_path).read_bytes()
    html = replay_html(data, title or f"Replay: {Path(viser_path).stem}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html, encoding="utf-8")
    return out.stat().st_size


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
