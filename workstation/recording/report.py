"""``workstation report RUN --out DIR``: figures of a run and a one-page HTML summary.

RUN is a simulate output folder (``frames.csv``), a folder with a ``telemetry.mcap`` or an
``.mcap`` file. The numbers are ``recording.summary.summarize`` over the ``track`` frames (for a
recording without a path: the frames with motion enabled, else all), and the page says which.
Figures (PNG, mm and s): ``paths.png`` (desired path and achieved tip in 3D, X–Z and Y–Z, the
worst point marked), ``errors.png`` (tip error, RCM distance and ε over time), ``motion.png``
(cable and joints over time); ``report.json`` (SI) and ``report.html`` (mm). A world run
(``simulate`` in a world) adds its wall contacts, and when it was also run without its sensor's
feedback (``simulate --compare-feedback``: ``RUN/without_feedback``), ``feedback.png``: the tip
error with and without it.
"""

from __future__ import annotations

import base64
import csv
import html
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from workstation.core import COVERAGE_COLUMN, FRAME_COLUMNS, WORLD_COLUMNS
from workstation.recording.files import MCAP_NAME
from workstation.recording.summary import Summary, SummaryError, summarize

#: Figure resolution [dpi].
DPI = 110


class ReportError(ValueError):
    """RUN cannot be reported on (the message says why)."""


@dataclass
class _RunInfo:
    name: str
    rate_hz: float
    speed_m_s: float


@dataclass
class Report:
    """What ``write_report`` wrote."""

    html: Path
    json: Path
    figures: list[Path] = field(default_factory=list)
    summary: Summary | None = None
    selection: str = "track"
    without_feedback: Summary | None = None


#: ``simulate --compare-feedback``'s run without the sensor's feedback, in this subfolder of a run.
WITHOUT_FEEDBACK = "without_feedback"
_TEXT_COLUMNS = ("status", "phase", "feedback")


def read_frames_csv(path: Path) -> dict[str, np.ndarray]:
    """``frames.csv`` as columns (numbers as float arrays, ``status``/``phase`` as object arrays)."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header = tuple(rows[0]) if rows else ()
    if header[-1:] == (COVERAGE_COLUMN,):  # appended by simulate after the others
        header = header[:-1]
    if not rows or header not in (FRAME_COLUMNS, (*FRAME_COLUMNS, *WORLD_COLUMNS)):
        raise ReportError(f"{path}: not a frames.csv (expected the columns {', '.join(FRAME_COLUMNS)})")
    body = rows[1:]
    out: dict[str, np.ndarray] = {}
    for j, c in enumerate(rows[0]):
        vals = [r[j] for r in body]
        out[c] = np.asarray(vals, dtype=object) if c in _TEXT_COLUMNS else np.asarray(vals, dtype=float)
    return out


def _columns_as_arrays(cols: dict[str, list[Any]]) -> dict[str, np.ndarray]:
    return {
        c: (np.asarray(v, dtype=object) if c in _TEXT_COLUMNS else np.asarray(v, dtype=float)) for c, v in cols.items()
    }


def load_run(
    run: str | Path, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, np.ndarray], _RunInfo, float, dict[str, Any] | None]:
    """Frames, run facts, ε [m] and the stored ``summary.json`` (None for a recording) of RUN."""
    p = Path(run)
    if p.is_dir() and (p / "frames.csv").is_file():
        data = read_frames_csv(p / "frames.csv")
        stored = None
        if (p / "summary.json").is_file():
            stored = json.loads((p / "summary.json").read_text())
            info = _RunInfo(str(stored["scenario"]), float(stored["rate_hz"]), float(stored["speed_m_s"]))
            eps = float(stored["eps_m"])
        else:
            dt = float(np.median(np.diff(data["t_s"]))) if len(data["t_s"]) > 1 else 1.0
            info, eps = _RunInfo(p.name, 1.0 / dt, math.nan), math.nan
        return data, info, eps, stored
    mcap = p / MCAP_NAME if p.is_dir() else p
    if not mcap.is_file():
        raise ReportError(f"{run}: neither a simulate folder (frames.csv) nor a telemetry .mcap")
    from workstation.recording.export import frames_columns
    from workstation.recording.reader import read_recording

    if progress is not None:
        progress(f"reading {mcap} ({mcap.stat().st_size / 1e6:.1f} MB)")
    rec = read_recording(mcap, topics={"/state", "/paths", "/coverage"})
    if not rec.states:
        raise ReportError(f"{mcap}: no control periods recorded")
    meta = rec.metadata.get("sdm.recording", {})
    cols = frames_columns(
        rec, (lambda i, n: progress(f"frames: {i}/{n}")) if progress is not None and len(rec.states) > 5000 else None
    )
    data = _columns_as_arrays(cols)
    speed = float(meta["speed_m_s"]) if "speed_m_s" in meta else math.nan
    if math.isnan(speed) and rec.paths:
        speed = float(rec.paths[-1]["speed_m_s"])
    eps = float(meta["eps_m"]) if "eps_m" in meta else float(rec.states[-1]["eps_m"])
    name = meta.get("scenario") or meta.get("id") or mcap.stem
    rate = float(meta.get("rate_hz") or rec.states[0]["rate_hz"])
    return data, _RunInfo(name, rate, speed), eps, None


def _selection(data: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], str]:
    """The frames with ``phase == "track"``; else enabled ones (relabelled), else all."""
    phase = data["phase"]
    if np.any(phase == "track"):
        return data, "track frames (the path after its first point was reached)"
    enabled = ~np.isin(phase, ["disabled", "estop"])
    sel, text = (enabled, "frames with motion enabled (no path ran)") if np.any(enabled) else (None, "all frames")
    out = dict(data)
    out["phase"] = np.where(sel if sel is not None else np.ones(len(phase), bool), "track", "other").astype(object)
    return out, text


def _figures(data: dict[str, np.ndarray], s: Summary, out: Path, sel: np.ndarray) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mm = 1e3
    t = data["t_s"]
    ref = np.column_stack([data[f"target_{a}_m"] for a in "xyz"]) * mm
    tip = np.column_stack([data[f"tip_{a}_m"] for a in "xyz"]) * mm
    worst = np.asarray(s.tip_error_max_at_m) * mm
    paths: list[Path] = []

    fig = plt.figure(figsize=(13, 4.6))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.plot(*ref[sel].T, color="tab:orange", lw=1.5, label="desired path")
    ax3.plot(*tip[sel].T, color="tab:blue", lw=0.9, label="achieved tip")
    ax3.scatter(*worst, color="red", s=40, marker="x", label=f"worst: {s.tip_error_max_m * mm:.3f} mm")
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.set_title("3D view")
    ax3.legend(loc="upper left", fontsize=8)
    for k, (i, j, name) in enumerate(((0, 2, "X–Z view"), (1, 2, "Y–Z view"))):
        ax = fig.add_subplot(1, 3, 2 + k)
        ax.plot(ref[sel, i], ref[sel, j], color="tab:orange", lw=1.5, label="desired path")
        ax.plot(tip[sel, i], tip[sel, j], color="tab:blue", lw=0.9, label="achieved tip")
        ax.plot(worst[i], worst[j], "rx", ms=9, mew=2, label="worst point")
        ax.set_xlabel(f"{'xyz'[i]} [mm]")
        ax.set_ylabel(f"{'xyz'[j]} [mm]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(name)
        if k == 0:
            ax.legend(fontsize=8)
    fig.suptitle(f"{s.scenario}: desired path and achieved tip positions (world frame)")
    fig.tight_layout()
    paths.append(out / "paths.png")
    fig.savefig(paths[-1], dpi=DPI)
    plt.close(fig)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    a1.plot(t, data["tip_error_m"] * mm, lw=0.8, color="tab:blue")
    a1.plot(s.tip_error_max_at_s, s.tip_error_max_m * mm, "rx", ms=9, mew=2, label="worst (track)")
    a1.set_ylabel("tip error [mm]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(t, data["rcm_dist_m"] * mm, lw=0.8, color="tab:red", label="RCM distance")
    if math.isfinite(s.eps_m):
        a2.axhline(s.eps_m * mm, color="k", ls="--", lw=1, label=f"ε = {s.eps_m * mm:.2f} mm")
    a2.set_ylabel("RCM distance [mm]")
    a2.set_xlabel("t [s]")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.suptitle("Tip error |tip − reference| and distance of the shaft axis from the RCM point")
    fig.tight_layout()
    paths.append(out / "errors.png")
    fig.savefig(paths[-1], dpi=DPI)
    plt.close(fig)

    fig, (b1, b2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    b1.plot(t, data["q_sdm_m"] * mm, color="tab:green", lw=1)
    b1.set_ylabel("cable q_sdm [mm]")
    b1.grid(alpha=0.3)
    for i in range(1, 7):
        q = data[f"q{i}"]
        b2.plot(t, np.degrees(q - q[0]), lw=1, label=f"θ{i}")
    b2.set_ylabel("joint angle − start [deg]")
    b2.set_xlabel("t [s]")
    b2.legend(fontsize=8, ncol=6)
    b2.grid(alpha=0.3)
    fig.suptitle("Cable and joint motion")
    fig.tight_layout()
    paths.append(out / "motion.png")
    fig.savefig(paths[-1], dpi=DPI)
    plt.close(fig)
    return paths


#: A simulate folder's coverage grid at the run's end (``headless.simulate.save_coverage``).
COVERAGE_NPZ = "coverage.npz"


def load_coverage_grid(run: str | Path) -> dict[str, Any] | None:
    """The run's coverage grid at its end as ``{origin_m, voxel_m, radius_m, inside, covered}``: a simulate
    folder's ``coverage.npz``, or a recording's last ``/coverage`` message with its masks (None: neither)."""
    p = Path(run)
    if (p / COVERAGE_NPZ).is_file():
        try:
            with np.load(p / COVERAGE_NPZ) as z:
                return {k: z[k] for k in ("origin_m", "voxel_m", "radius_m", "inside", "covered")}
        except (OSError, KeyError, ValueError):
            return None
    mcap = p / MCAP_NAME if p.is_dir() else p
    if not mcap.is_file():
        return None
    from workstation.core import unpack_mask
    from workstation.recording.reader import read_recording

    masks = [c for c in read_recording(mcap, topics={"/coverage"}).coverage if c.get("covered_mask")]
    if not masks:
        return None
    last = masks[-1]
    nx, ny, nz = (int(v) for v in last["shape"])
    shape = (nx, ny, nz)
    return {
        "origin_m": np.asarray(last["origin_m"], dtype=float),
        "voxel_m": float(last["voxel_m"]),
        "radius_m": float(last["radius_m"]),
        "inside": unpack_mask(base64.b64decode(last["inside_mask"]), shape),
        "covered": unpack_mask(base64.b64decode(last["covered_mask"]), shape),
    }


def _coverage_figure(t_s: np.ndarray, coverage: np.ndarray, grid: dict[str, Any] | None, out: Path) -> Path:
    """``coverage.png``: the lesion's coverage over time and, with the grid, what is left of the lesion in two
    projections (per column of voxels along world y and along z: the share of its inside voxels not swept)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 3 if grid is not None else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.4), squeeze=False)
    a0 = axes[0, 0]
    a0.plot(t_s, coverage * 100, color="tab:cyan", lw=1.4)
    a0.set_xlabel("t [s]")
    a0.set_ylabel("lesion swept [%]")
    a0.set_title(f"coverage: {coverage[-1] * 100:.2f} % at the end")
    a0.grid(alpha=0.3)
    if grid is not None:
        inside, covered = grid["inside"].astype(bool), grid["covered"].astype(bool)
        h, o = float(grid["voxel_m"]) * 1e3, np.asarray(grid["origin_m"], dtype=float) * 1e3
        cmap = matplotlib.colormaps["RdYlGn_r"].with_extremes(bad="white")
        for ax, axis, (i, j) in zip(axes[0, 1:], (1, 2), ((0, 2), (0, 1)), strict=True):
            n_in = inside.sum(axis=axis)
            left = (inside & ~covered).sum(axis=axis) / np.maximum(n_in, 1)
            img = np.ma.masked_where(n_in == 0, left)
            extent = (
                o[i] - h / 2,
                o[i] + (inside.shape[i] - 0.5) * h,
                o[j] - h / 2,
                o[j] + (inside.shape[j] - 0.5) * h,
            )
            im = ax.imshow(img.T, origin="lower", extent=extent, cmap=cmap, vmin=0.0, vmax=1.0, interpolation="nearest")
            ax.set_xlabel(f"{'xyz'[i]} [mm]")
            ax.set_ylabel(f"{'xyz'[j]} [mm]")
            ax.set_title(f"left along {'xyz'[axis]}: {int((inside & ~covered).sum())} voxels")
            fig.colorbar(im, ax=ax, fraction=0.046, label="share of the column not swept")
    r = (
        f", tool radius {float(grid['radius_m']) * 1e3:g} mm, {float(grid['voxel_m']) * 1e3:g} mm voxels"
        if grid is not None
        else ""
    )
    fig.suptitle(f"What the tool swept of the lesion{r} (green: swept, red: left)")
    fig.tight_layout()
    path = out / "coverage.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _feedback_figure(
    data: dict[str, np.ndarray], s: Summary, other: dict[str, np.ndarray], o: Summary, out: Path
) -> Path:
    """``feedback.png``: the true tip error over time with the sensor's feedback and without it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mm = 1e3
    sensor = (s.feedback or {}).get("sensor", "sensor")
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot(
        other["t_s"],
        other["tip_error_m"] * mm,
        lw=0.8,
        color="tab:gray",
        label=(f"model only (no feedback): mean {o.tip_error_mean_m * mm:.3f}, max {o.tip_error_max_m * mm:.3f} mm"),
    )
    ax.plot(
        data["t_s"],
        data["tip_error_m"] * mm,
        lw=0.8,
        color="tab:blue",
        label=(f"{sensor} feedback: mean {s.tip_error_mean_m * mm:.3f}, max {s.tip_error_max_m * mm:.3f} mm"),
    )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("true tip error [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("True tip error with and without the tip sensor's feedback (same world)")
    fig.tight_layout()
    path = out / "feedback.png"
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _world_rows(s: Summary, o: Summary | None) -> list[tuple[str, str]]:
    """The HTML rows of a world run."""
    if s.world is None:
        return []
    mm = 1e3
    fb = s.feedback or {}
    rows = [
        ("world", f"{s.world.get('name', 'custom')} (seed {s.world.get('seed')})"),
        ("tip correction", f"sensor {fb.get('sensor', 'none')}, {fb.get('snake_model', 'one-curve')} snake model"),
        (
            "true shaft to hole, max",
            f"{(s.true_rcm_dist_max_m or 0.0) * mm:.4f} mm (clearance {(s.hole_clearance_m or 0.0) * mm:.2f} mm)",
        ),
        ("wall contact frames", str(s.wall_contact_frames)),
    ]
    if o is not None:
        rows.append(
            (
                "without feedback",
                f"tip error mean {o.tip_error_mean_m * mm:.4f} mm, max "
                f"{o.tip_error_max_m * mm:.4f} mm, wall contact frames {o.wall_contact_frames}",
            )
        )
    rows += [("FAILED", f) for f in s.failures]
    return rows


def _html(s: Summary, figures: list[Path], selection: str, source: str, o: Summary | None = None) -> str:
    mm = 1e3
    rows = [
        ("source", source),
        ("scenario / recording", s.scenario),
        ("frames (used)", f"{s.frames} ({s.track_frames} {selection}) at {s.rate_hz:g} Hz, {s.duration_s:.2f} s"),
        ("tip speed", f"{s.speed_m_s * mm:.2f} mm/s" if math.isfinite(s.speed_m_s) else "–"),
        ("tip error mean ± std", f"{s.tip_error_mean_m * mm:.4f} ± {s.tip_error_std_m * mm:.4f} mm"),
        ("tip error p99 / max", f"{s.tip_error_p99_m * mm:.4f} / {s.tip_error_max_m * mm:.4f} mm"),
        (
            "worst point",
            f"t = {s.tip_error_max_at_s:.3f} s at ("
            + ", ".join(f"{v * mm:.2f}" for v in s.tip_error_max_at_m)
            + ") mm",
        ),
        ("model vs plant tip, max", f"{s.model_error_max_m * mm:.4f} mm"),
        ("RCM distance max (ε)", f"{s.rcm_dist_max_m * mm:.4f} mm ({s.eps_m * mm:.2f} mm)"),
        ("cable range used", f"{s.cable_min_m * mm:.3f} .. {s.cable_max_m * mm:.3f} mm"),
        ("step median / p99 / max", f"{s.step_us_median:.0f} / {s.step_us_p99:.0f} / {s.step_us_max:.0f} µs"),
        ("held frames", f"{s.held_frames} {s.statuses}"),
        *([("lesion coverage at the end", f"{s.coverage_final * 100:.2f} %")] if s.coverage_final is not None else []),
        *_world_rows(s, o),
    ]
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    imgs = "\n".join(f'<img src="{f.name}" alt="{f.stem}">' for f in figures)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Report: {html.escape(s.scenario)}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em; }}
table {{ border-collapse: collapse; margin-bottom: 1em; }}
th {{ text-align: left; font-weight: normal; color: #555; padding: 0.15em 1.5em 0.15em 0; }}
td {{ font-variant-numeric: tabular-nums; }}
img {{ max-width: 100%; display: block; margin: 0.5em 0; }}
</style></head>
<body><h1>Run report: {html.escape(s.scenario)}</h1>
<table id="numbers">
{table}
</table>
{imgs}
<p>Figures: world frame (UR5 base, z up), mm. Desired path = the reference handed to the controller;
tip = the measured (plant) tip. Numbers: <code>report.json</code> (SI units).</p>
</body></html>
"""


def write_report(run: str | Path, out: str | Path, progress: Callable[[str], None] | None = None) -> Report:
    """Write ``paths.png``, ``errors.png``, ``motion.png``, ``report.json`` and ``report.html`` into ``out``."""
    say = progress or (lambda _m: None)
    data, info, eps, stored = load_run(run, progress)
    if len(data["t_s"]) < 2:
        raise ReportError(f"{run}: fewer than two frames")
    used, selection = _selection(data)
    say(f"summary of {len(data['t_s'])} frames ({selection})")
    summary = _summary(run, info, eps, used, stored)
    other = Path(run) / WITHOUT_FEEDBACK
    o_data, o_summary = None, None
    if (other / "frames.csv").is_file():
        o_data, o_info, o_eps, o_stored = load_run(other)
        o_summary = _summary(other, o_info, o_eps, _selection(o_data)[0], o_stored)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say("figures: paths, errors, motion" + (", feedback" if o_data is not None else ""))
    sel = used["phase"] == "track"
    figures = _figures(data, summary, out, sel)
    if o_data is not None and o_summary is not None:
        figures.append(_feedback_figure(data, summary, o_data, o_summary, out))
    if COVERAGE_COLUMN in data and len(data[COVERAGE_COLUMN]):
        grid = load_coverage_grid(run)
        figures.append(_coverage_figure(data["t_s"], data[COVERAGE_COLUMN].astype(float), grid, out))
    json_path = out / "report.json"
    body = {**summary.to_dict(), "selection": selection}
    if o_summary is not None:
        body["without_feedback"] = o_summary.to_dict()
    json_path.write_text(json.dumps(body, indent=2) + "\n")
    html_path = out / "report.html"
    html_path.write_text(_html(summary, figures, selection, str(run), o_summary), encoding="utf-8")
    return Report(html_path, json_path, figures, summary, selection, o_summary)


def _summary(
    run: str | Path, info: _RunInfo, eps: float, used: dict[str, np.ndarray], stored: dict[str, Any] | None
) -> Summary:
    """The figures of the selected frames; a world run's (its ``summary.json``'s world) with them."""
    try:
        summary = summarize(info, eps, used)
    except SummaryError as exc:
        raise ReportError(f"{run}: {exc}") from None
    if stored is not None and stored.get("world") is not None and "wall_contact" in used:
        summary = summary.with_world(
            stored["world"], float(stored.get("hole_clearance_m") or 0.0), stored.get("feedback") or {}, used
        )
    return summary
