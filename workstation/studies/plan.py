"""A finished reach study as ``serve --plan DIR`` shows it: the recommendation, every case's
coverage, and per hole the voxels its best insertion holds (to colour the lesion).

The plan is plain data (a JSON-ready dict), because the API and the scene sit below this package::

    {"study": str, "dir": str, "voxel_m": float, "lesion_hole": str,
     "best": {"hole", "insertion_m", "coverage"} | None, "hole_ranking": [str],
     "cases": [{"hole", "insertion_m", "status", "error", "coverage", "n_voxels", "n_reachable",
                "tilt_mean_deg", "rank"}],
     "voxels": {hole: {"insertion_m", "coverage", "points_m": [[x, y, z]], "reachable": [bool]}}}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from workstation.studies.outputs import reach_summary


class PlanError(ValueError):
    """The folder does not hold a usable reach study; the message says why."""


def load_plan(folder: str | Path) -> dict[str, Any]:
    """Read a reach study's ``summary.json`` and ``results.parquet`` from ``folder``."""
    d = Path(folder)
    try:
        summary = json.loads((d / "summary.json").read_text())
    except FileNotFoundError:
        raise PlanError(f"{d} holds no study (no summary.json): make one with workstation sweep") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise PlanError(f"{d}/summary.json cannot be read: {exc}") from None
    if not isinstance(summary, dict) or summary.get("kind") != "reach":
        kind = summary.get("kind", "unknown") if isinstance(summary, dict) else "unreadable"
        raise PlanError(f"{d} holds a {kind} study, not a reach plan")
    try:
        import pyarrow.parquet as pq

        rows = pq.read_table(d / "results.parquet").to_pylist()
    except FileNotFoundError:
        raise PlanError(f"{d} has no results.parquet (the study finished no case)") from None
    except Exception as exc:  # noqa: BLE001 - a damaged file: say so in one line
        raise PlanError(f"{d}/results.parquet cannot be read: {exc}") from None
    need = {"hole", "insertion_m", "status", "coverage", "voxels_m", "reachable", "case_id", "index"}
    if rows and not need <= set(rows[0]):
        raise PlanError(f"{d}/results.parquet lacks the columns {sorted(need - set(rows[0]))}")
    table, info = reach_summary(rows, str(summary.get("lesion_hole", "")))
    rank_of = {r["case_id"]: t["rank"] for r, t in zip(rows, table, strict=True)}
    cases = [
        {
            k: r.get(k)
            for k in (
                "hole",
                "insertion_m",
                "status",
                "error",
                "coverage",
                "n_voxels",
                "n_reachable",
                "tilt_mean_deg",
                "rank",
            )
        }
        for r in table
    ]
    voxels: dict[str, dict[str, Any]] = {}
    for r in sorted((r for r in rows if r["status"] == "ok"), key=lambda r: rank_of[r["case_id"]]):
        if r["hole"] not in voxels:  # each hole's best-ranked depth
            voxels[r["hole"]] = {
                "insertion_m": r["insertion_m"],
                "coverage": r["coverage"],
                "points_m": r["voxels_m"],
                "reachable": r["reachable"],
            }
    return {
        "study": str(summary.get("study", d.name)),
        "dir": str(d.resolve()),
        "voxel_m": summary.get("voxel_m"),
        "lesion_hole": info["lesion_hole"],
        "best": info["best"],
        "hole_ranking": info["hole_ranking"],
        "cases": cases,
        "voxels": voxels,
    }
