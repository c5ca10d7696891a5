"""Make ``seed_lesion.json``: the 2014 report's experiment on our anatomy.

A closed path on the boundary of a simulated lesion (an ellipsoid of ~12 cm³ inside a 7 cm
cube) behind the cup's primary screw hole, with one sharp corner, 4 cm of straight shaft
inside at the start, followed at 5 mm/s (a slow, clinically plausible curettage speed) at the
125 Hz servo rate of a CB3 UR5. Run: ``python assets/scenarios/make_seed_lesion.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from workstation.core import DEFAULT_ANATOMY


def make(n_points: int = 240) -> dict[str, object]:
    a = DEFAULT_ANATOMY
    hole = a.holes()[a.lesion_hole]
    path = a.lesion_boundary_path(n_points)
    span = path.max(axis=0) - path.min(axis=0)
    assert np.all(span < 0.07), "the path must fit in the report's 7 cm cube"
    return {
        "name": "seed_lesion",
        "description": (
            "2014 report experiment: closed lesion-boundary path with one sharp corner "
            f"(the first point), {a.lesion_volume_m3 * 1e6:.1f} cm^3 lesion behind {hole.name}, "
            "4 cm of shaft inside at the start, 5 mm/s, 125 Hz."
        ),
        "rate_hz": 125,
        "entry": {
            "point_m": [round(v, 6) for v in hole.point_m],
            "axis": [round(v, 6) for v in hole.axis],
            "insertion_m": 0.04,
        },
        "path_m": [[round(float(v), 6) for v in p] for p in path],
        "speed_m_s": 0.005,
        "closed": True,
    }


def main() -> None:
    out = Path(__file__).with_name("seed_lesion.json")
    out.write_text(json.dumps(make(), indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
