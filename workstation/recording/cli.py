"""``workstation export`` and ``workstation report``: one line per error, exit code 2."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from workstation.recording.files import MCAP_NAME, VISER_NAME
from workstation.recording.reader import RecordingError


def _resolve(run: str, name: str) -> Path | None:
    p = Path(run)
    if p.is_dir():
        return p / name if (p / name).is_file() else None
    return p if p.is_file() and p.name.endswith(Path(name).suffix) else None


def main_export(run: str, csv_out: str | None, html_out: str | None) -> int:
    from workstation.recording.export import export_csv, export_html

    if csv_out is None and html_out is None:
        print("error: give --csv OUT.csv and/or --html OUT.html", file=sys.stderr)
        return 2
    try:
        if csv_out is not None:
            src = _resolve(run, MCAP_NAME)
            if src is None:
                print(f"error: {run}: no telemetry .mcap there (for --csv)", file=sys.stderr)
                return 2
            t0 = time.perf_counter()
            n = export_csv(
                src, csv_out, progress=lambda i, n: print(f"export: {i}/{n} frames", flush=True) if n > 5000 else None
            )
            print(f"wrote {csv_out}: {n} frames in {time.perf_counter() - t0:.1f} s")
        if html_out is not None:
            src = _resolve(run, VISER_NAME)
            if src is None:
                print(f"error: {run}: no .viser scene recording there (for --html)", file=sys.stderr)
                return 2
            size = export_html(src, html_out)
            print(f"wrote {html_out}: {size / 1e6:.2f} MB (plays from disk)")
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


def main_report(run: str, out: str) -> int:
    from workstation.recording.report import ReportError, write_report

    try:
        res = write_report(run, out, progress=lambda m: print(m, flush=True))
    except (ReportError, RecordingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {res.html} and {len(res.figures)} figures into {out}")
    return 0
