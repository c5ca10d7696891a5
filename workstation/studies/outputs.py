"""A study's tables: ``results.parquet`` (one row per case), ``summary.csv``, ``summary.json`` and
``report.html`` (its figures inline: coverage per hole and depth; error CDFs per sensor)."""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path
from typing import Any

from workstation.studies.reach import rank_cases
from workstation.studies.robustness import distribution

REACH_SUMMARY = (
    "rank",
    "hole",
    "insertion_m",
    "status",
    "coverage",
    "n_reachable",
    "n_voxels",
    "tilt_mean_deg",
    "tilt_max_deg",
    "task_s",
    "error",
)


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """``rows`` as a Parquet table (every key of any row a column; missing values null)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns: list[str] = []
    for r in rows:
        columns += [k for k in r if k not in columns]
    table = pa.Table.from_pylist([{c: _clean(r.get(c)) for c in columns} for r in rows])
    pq.write_table(table, path)


def _clean(v: Any) -> Any:
    """NaN as null (Parquet readers take null as missing; NaN is a value)."""
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def reach_summary(rows: list[dict[str, Any]], lesion_hole: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The ``summary.csv`` rows (the study's order, with each ok case's rank) and the best case."""
    ranked = rank_cases(rows)
    rank = {r["case_id"]: i + 1 for i, r in enumerate(ranked)}
    table = [{k: r.get(k) for k in REACH_SUMMARY} | {"rank": rank.get(r["case_id"])} for r in rows]
    holes: list[str] = []
    for r in ranked:
        if r["hole"] not in holes:
            holes.append(r["hole"])
    best = ranked[0] if ranked else None
    info = {
        "best": None
        if best is None
        else {"hole": best["hole"], "insertion_m": best["insertion_m"], "coverage": best["coverage"]},
        "hole_ranking": holes,
        "lesion_hole": lesion_hole,
    }
    return table, info


def robustness_summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per scenario × sensor: runs, failures, and the distributions of the runs' mean and max tip
    error [m], held frames, and the wall-contact frames and runs with any (world runs; None without)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["sensor"]), []).append(r)
    out = []
    for (scenario, sensor), rs in groups.items():
        ok = [r for r in rs if r["status"] == "ok"]
        mean = distribution([r["tip_error_mean_m"] for r in ok])
        mx = distribution([r["tip_error_max_m"] for r in ok])
        walls = [int(r["wall_contact_frames"]) for r in ok if r.get("wall_contact_frames") is not None]
        out.append(
            {
                "scenario": scenario,
                "sensor": sensor,
                "runs": len(rs),
                "failed": len(rs) - len(ok),
                **{f"tip_error_mean_{k}_m": v for k, v in mean.items()},
                **{f"tip_error_max_{k}_m": v for k, v in mx.items()},
                "held_frames": sum(int(r["held_frames"]) for r in ok),
                "wall_contact_frames": sum(walls) if walls else None,
                "wall_contact_runs": sum(1 for w in walls if w > 0) if walls else None,
                "first_error": next((r["error"] for r in rs if r["status"] != "ok"), ""),
            }
        )
    return out


def write_csv(table: list[dict[str, Any]], path: Path) -> None:
    cols = list(table[0]) if table else []
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for row in table:
            w.writerow({k: ("" if v is None else v) for k, v in row.items()})


def write_json(obj: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(obj, indent=2, allow_nan=False, default=str) + "\n")


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()


def _reach_figure(rows: list[dict[str, Any]]) -> str:
    from matplotlib.figure import Figure

    holes = list(dict.fromkeys(r["hole"] for r in rows))
    depths = sorted({r["insertion_m"] for r in rows})
    fig = Figure(figsize=(6.5, 3.2))
    ax = fig.subplots()
    width = 0.8 / max(1, len(depths))
    for j, d in enumerate(depths):
        cov = []
        for h in holes:
            r = next((x for x in rows if x["hole"] == h and x["insertion_m"] == d), None)
            cov.append(100 * r["coverage"] if r and r.get("coverage") is not None else 0.0)
        ax.bar(
            [i + (j - (len(depths) - 1) / 2) * width for i in range(len(holes))], cov, width, label=f"{d * 1000:g} mm"
        )
    ax.set_xticks(range(len(holes)), holes)
    ax.set_ylabel("lesion held [%]")
    ax.set_ylim(0, 105)
    ax.legend(title="insertion", fontsize=8)
    ax.set_title("Coverage per hole and insertion depth")
    return _png(fig)


def _cdf_figure(rows: list[dict[str, Any]], column: str, title: str) -> str:
    import numpy as np
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.2))
    ax = fig.subplots()
    groups: dict[str, list[float]] = {}
    for r in rows:
        if r["status"] == "ok":
            groups.setdefault(f"{r['scenario']} / {r['sensor']}", []).append(1000 * r[column])
    for label, vals in groups.items():
        v = np.sort(vals)
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=label)
    ax.set_xlabel(f"{title} [mm]")
    ax.set_ylabel("fraction of runs")
    ax.set_title(f"{title}: CDF over runs, per scenario / sensor")
    if groups:
        ax.legend(fontsize=8)
    return _png(fig)


def write_report(
    kind: str, rows: list[dict[str, Any]], table: list[dict[str, Any]], info: dict[str, Any], path: Path
) -> None:
    """A one-page HTML report: the run's facts, the figures (inline PNG) and the summary table."""
    figs = (
        [_reach_figure(rows)]
        if kind == "reach"
        else [
            _cdf_figure(rows, "tip_error_mean_m", "mean tip error"),
            _cdf_figure(rows, "tip_error_max_m", "max tip error"),
        ]
    )
    facts = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(json.dumps(v, default=str))}</td></tr>"
        for k, v in info.items()
    )
    cols = list(table[0]) if table else []
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(r.get(c)))}</td>" for c in cols) + "</tr>" for r in table)
    imgs = "".join(f'<p><img alt="figure" src="data:image/png;base64,{f}"></p>' for f in figs)
    path.write_text(
        "<!doctype html><html><head><meta charset='utf-8'><title>Study report</title>"
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px;text-align:left}</style></head><body>"
        f"<h1>{html.escape(str(info.get('study', 'study')))} ({html.escape(kind)})</h1>"
        f"<table>{facts}</table>{imgs}<h2>Summary</h2><table><tr>{head}</tr>{body}</table></body></html>\n"
    )


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
