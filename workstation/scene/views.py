"""The surgeon's camera views (world frame, metres) and the view buttons' names.

A view is ``(position, look_at, up)``; all are computed from the anatomy and the docked hole:
- *site*: the cup, the shaft's last centimetres, the snake and the lesion fill the view (the page opens on it);
- *along the shaft*: from outside the hole, a little off the shaft axis, looking down it into the lesion;
- *behind the cup*: from beyond the lesion looking back at the hole (the cup is translucent);
- *whole robot*: the arm, the tool and the patient.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from workstation.core import Anatomy, FloatArray

SITE, SHAFT, BEHIND, ROBOT = "site", "along the shaft", "behind the cup", "whole robot"
#: The view buttons, in order.
VIEW_NAMES = (SITE, SHAFT, BEHIND, ROBOT)
#: The site view's distance from the site's middle, in spans (hole to lesion centre, at least the cup's diameter).
SITE_SPANS = 3.0


class View(NamedTuple):
    position: FloatArray
    look_at: FloatArray
    up: FloatArray


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v, dtype=float) / float(np.linalg.norm(v))


def _side(axis: FloatArray) -> FloatArray:
    """A unit vector ⟂ ``axis``, as horizontal as the axis allows."""
    ref = np.array([0.0, 0.0, 1.0]) if abs(float(axis[2])) < 0.95 else np.array([1.0, 0.0, 0.0])
    return _unit(np.cross(axis, ref))


def views(anatomy: Anatomy, rcm_m: FloatArray, entry_axis: FloatArray, lesion_center_m: FloatArray) -> dict[str, View]:
    """The four views for the tool docked at ``rcm_m`` with the hole's unit ``entry_axis`` (into the body)."""
    rcm = np.asarray(rcm_m, dtype=float)
    axis = _unit(entry_axis)
    lesion = np.asarray(lesion_center_m, dtype=float)
    cup = np.asarray(anatomy.cup_center_m, dtype=float)
    z = np.array([0.0, 0.0, 1.0])
    up = z if abs(float(axis[2])) < 0.95 else np.array([1.0, 0.0, 0.0])
    side = _side(axis)
    mid = (rcm + lesion + cup) / 3.0  # the hole, the lesion and the cup in the middle of the site view
    span = max(float(np.linalg.norm(lesion - rcm)), anatomy.cup_outer_diameter_m)
    # site: from the side of the shaft, a little above and behind the hole, ~3 spans away
    site_dir = _unit(side + 0.5 * up - 0.4 * axis)
    out = {
        SITE: View(mid + SITE_SPANS * span * site_dir, mid, up),
        SHAFT: View(rcm - 2.5 * span * axis + 0.25 * span * side + 0.25 * span * up, lesion, up),
        BEHIND: View(lesion + 3.0 * span * _unit(axis + 0.3 * side + 0.2 * up), rcm, up),
        ROBOT: View(
            np.array([cup[0] + 0.75, cup[1] - 1.1, cup[2] + 0.75]),
            np.array([0.55 * cup[0], 0.55 * cup[1], cup[2] + 0.15]),
            z,
        ),
    }
    return out
