"""Random lesion-boundary scenarios in the range the controller must handle (not tuned to one path).

Entries: points 0.35–0.65 m from the UR5 base axis at heights −0.05 to 0.25 m, axes within
35° of straight down; closed paths with a sharp corner 4–9 cm beyond the entry, at 125 Hz and
5 mm/s. Shapes: a teardrop projected on an ellipsoidal lesion (like the seed), a triangle, and
a rectangle, each in a random plane. Used by the accuracy benchmark and the tests.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

SHAPES = ("teardrop", "triangle", "rectangle")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def random_entry(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random entry point [m] and unit axis into the body (within 35° of −z)."""
    rad = rng.uniform(0.35, 0.65)
    az = rng.uniform(-math.pi, math.pi)
    z = rng.uniform(-0.05, 0.25)
    point = np.array([rad * math.cos(az), rad * math.sin(az), z])
    tilt = math.radians(35.0) * math.sqrt(rng.uniform(0.0, 1.0))
    turn = rng.uniform(-math.pi, math.pi)
    axis = np.array([math.sin(tilt) * math.cos(turn), math.sin(tilt) * math.sin(turn), -math.cos(tilt)])
    return point, axis


def random_path(rng: np.random.Generator, point: np.ndarray, axis: np.ndarray, shape: str, n: int = 200) -> np.ndarray:
    """A closed path with its sharp corner first, 4–9 cm from the entry. Shape (N, 3)."""
    e1 = _unit(np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0]))
    e2 = np.cross(axis, e1)
    # Corner: 4–9 cm from the entry, within 20° of the axis.
    dist = rng.uniform(0.04, 0.09)
    off = math.radians(20.0) * rng.uniform(0.0, 1.0)
    phi = rng.uniform(-math.pi, math.pi)
    corner_dir = math.cos(off) * axis + math.sin(off) * (math.cos(phi) * e1 + math.sin(phi) * e2)
    corner = point + dist * corner_dir
    # The shape's plane: random, but not edge-on to the entry direction.
    normal = _unit(corner_dir + rng.normal(0.0, 0.6, 3))
    u = _unit(np.cross(normal, corner_dir))
    w = np.cross(normal, u)
    size = rng.uniform(0.012, 0.02)
    # The shape extends from the corner toward the entry or away from it, so it stays in 3.5–10 cm.
    toward = -1.0 if dist > 0.065 else 1.0
    if shape == "teardrop":
        t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        x = (np.cos(t) - 1.0) * size  # corner at the origin
        y = np.sin(t) * np.abs(np.sin(t / 2)) * size
        pts = corner + np.outer(-toward * x, w) + np.outer(y, u)
        # Bulge out of the plane like a lesion boundary (smooth away from the corner).
        pts += np.outer(0.25 * size * np.sin(t / 2) ** 2, normal)
        return pts
    if shape == "triangle":
        a = corner
        b = corner + size * 2.0 * (toward * 0.9 * w + 0.5 * u)
        c = corner + size * 2.0 * (toward * 0.9 * w - 0.5 * u)
        verts = [a, b, c]
    elif shape == "rectangle":
        a = corner
        b = corner + size * 1.6 * u
        c = b + size * 1.4 * toward * w
        d = corner + size * 1.4 * toward * w
        verts = [a, b, c, d]
    else:
        raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")
    closed = [*verts, verts[0]]
    per_side = max(2, n // len(verts))
    seg = [np.linspace(p, q, per_side, endpoint=False) for p, q in zip(closed[:-1], closed[1:], strict=True)]
    return np.vstack(seg)


#: Paths are redrawn until every point is this far from the entry [m]: the tool's tip reaches
#: ~33–121 mm from the RCM (snake length; shaft length), with a few mm to spare.
PATH_DISTANCE_RANGE_M = (0.036, 0.115)


def random_scenario(seed: int, shape: str | None = None) -> dict[str, Any]:
    """A scenario dict (see ``headless.scenario``) drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    shape = shape or SHAPES[seed % len(SHAPES)]
    point, axis = random_entry(rng)
    lo, hi = PATH_DISTANCE_RANGE_M
    for _ in range(100):
        path = random_path(rng, point, axis, shape)
        dist = np.linalg.norm(path - point, axis=1)
        if dist.min() >= lo and dist.max() <= hi:
            break
    return {
        "name": f"random_{shape}_{seed}",
        "rate_hz": 125,
        "entry": {"point_m": point.tolist(), "axis": axis.tolist(), "insertion_m": 0.04},
        "path_m": path.tolist(),
        "speed_m_s": 0.005,
        "closed": True,
    }
