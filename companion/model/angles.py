"""Angles: the one wrap the companion uses.

Convention: an angle is wrapped to (−π, π]: π stays π, −π becomes π. ``wrap_angle_rad(a) − a`` is always
a whole multiple of 2π. (The bundled vehicle has its own copy with the same convention, in
``sim_vehicle/frames.py``: it never imports the companion.)
"""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


def wrap_angle_rad(a: float) -> float:
    """``a`` (rad) wrapped to (−π, π]."""
    w = math.fmod(a + math.pi, _TWO_PI)
    if w <= 0.0:
        w += _TWO_PI
    return w - math.pi
