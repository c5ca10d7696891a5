"""The output folder as the study goes: each finished case (``cases/<id>.json``) and each finished
chunk of an unfinished reach case (``parts/<id>/<k>.json``), written atomically as they arrive, so
a killed or interrupted study keeps every finished case and ``--resume`` starts from them."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any


def _write_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj))
    os.replace(tmp, path)


def _read(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None  # not there, or cut short by a kill before its rename (then it is redone)
    return data if isinstance(data, dict) else None


class Store:
    """Finished cases and chunks under ``out`` (JSON; NaN allowed)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.cases_dir = out / "cases"
        self.parts_dir = out / "parts"

    def finished_ids(self) -> set[str]:
        """Ids of the finished cases in the folder (of this study or another one)."""
        if not self.cases_dir.is_dir():
            return set()
        return {p.stem for p in self.cases_dir.glob("*.json")}

    def holds_results(self) -> bool:
        """True when the folder already holds a study's results (finished cases, chunks or tables)."""
        return bool(self.finished_ids()) or self.parts_dir.is_dir() or (self.out / "results.parquet").exists()

    def case(self, case_id: str) -> dict[str, Any] | None:
        return _read(self.cases_dir / f"{case_id}.json")

    def save_case(self, row: dict[str, Any]) -> None:
        _write_atomic(self.cases_dir / f"{row['case_id']}.json", row)
        shutil.rmtree(self.parts_dir / row["case_id"], ignore_errors=True)

    def part(self, case_id: str, k: int) -> dict[str, Any] | None:
        return _read(self.parts_dir / case_id / f"{k}.json")

    def save_part(self, case_id: str, k: int, result: dict[str, Any]) -> None:
        _write_atomic(self.parts_dir / case_id / f"{k}.json", result)

    def tidy(self) -> None:
        """Remove the parts folder once it is empty."""
        if self.parts_dir.is_dir() and not any(self.parts_dir.iterdir()):
            self.parts_dir.rmdir()
