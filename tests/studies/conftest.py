"""A small reach study run once on a local Ray with 2 workers, for the tests that compare with it."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from workstation.studies import Study, parse_study, run_study

SMALL_REACH = {
    "kind": "reach",
    "name": "small_reach",
    "reach": {
        "holes": ["hole_1", "hole_2"],
        "insertion_m": [0.04],
        "voxel_m": 0.006,
        "chunk_voxels": 16,
        "controller": {"entry_cone_deg": 20},
    },
}


def small_reach_study() -> Study:
    return parse_study(SMALL_REACH)


def small_reach_toml(path: Path) -> Path:
    """The small study as a TOML file (for the command line)."""
    path.write_text(
        'kind = "reach"\nname = "small_reach"\n[reach]\nholes = ["hole_1", "hole_2"]\ninsertion_m = [0.04]\n'
        "voxel_m = 0.006\nchunk_voxels = 16\n[reach.controller]\nentry_cone_deg = 20\n"
    )
    return path


def results(out: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    return sorted(pq.read_table(out / "results.parquet").to_pylist(), key=lambda r: r["index"])


#: The columns that depend on where and how fast a case ran, not on its inputs.
TIMING_COLUMNS = {"task_s", "nodes", "node", "pid", "run_s", "step_us_median"}


def outcome(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows without their timing and placement columns."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@dataclass
class Done:
    out: Path
    summary: dict[str, Any]
    rows: list[dict[str, Any]]


@pytest.fixture(scope="session")
def small_reach(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Done]:
    out = tmp_path_factory.mktemp("small_reach")
    summary = run_study(small_reach_study(), out, workers=2, quiet=True)
    yield Done(out, summary, results(out))
