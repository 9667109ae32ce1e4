"""Where to hand the vehicle over to the autopilot's hold when obstacles move.

The autopilot's hold knows no obstacle: a vehicle held on a moving obstacle's path is hit when the obstacle
comes round again (scenario (c)). Before the hand-over the companion therefore flies, with the CBF on, to the
point of the mission area that is farthest from everything it has seen: each static obstacle, and every
position at which it tracked a moving obstacle during the flight (the disk of its radius around each). The
candidates are a grid over the area the flight used (the reference, the start, the obstacles' observed
positions) widened by ``widen_m``, above the ground. This assumes that an obstacle's future stays where its
past was; it is a heuristic, not a guarantee. Pure: no clock, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from companion.control.reference import RefSample


@dataclass(frozen=True)
class Disk:
    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True)
class ParkPoint:
    x_m: float
    y_m: float
    clearance_m: float  # to the nearest disk edge (static obstacle or a seen position of a moving one)


def park_point(area_points: Sequence[tuple[float, float]], disks: Sequence[Disk], *, widen_m: float = 1.0,
               step_m: float = 0.25, min_y_m: float | None = None) -> ParkPoint:
    """The grid point of the widened bounding box of ``area_points`` (and the disks) with the largest
    clearance to every disk; ties go to the point nearest the first area point (the current position)."""
    if not area_points:
        raise ValueError("park_point needs at least one area point")
    pts = np.asarray(area_points, dtype=float).reshape(-1, 2)
    d = np.asarray([(k.x_m, k.y_m, k.radius_m) for k in disks], dtype=float).reshape(-1, 3)
    lo = np.minimum(pts.min(axis=0), (d[:, :2] - d[:, 2:]).min(axis=0) if len(d) else np.inf) - widen_m
    hi = np.maximum(pts.max(axis=0), (d[:, :2] + d[:, 2:]).max(axis=0) if len(d) else -np.inf) + widen_m
    if min_y_m is not None:
        lo[1] = max(lo[1], min_y_m)
        hi[1] = max(hi[1], lo[1])
    gx = lo[0] + step_m * np.arange(int(np.floor((hi[0] - lo[0]) / step_m)) + 1)
    gy = lo[1] + step_m * np.arange(int(np.floor((hi[1] - lo[1]) / step_m)) + 1)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    if len(d):
        clear = (np.hypot(X[:, None] - d[None, :, 0], Y[:, None] - d[None, :, 1]) - d[None, :, 2]).min(axis=1)
    else:
        clear = np.full(X.shape, np.inf)
    dist = np.hypot(X - pts[0, 0], Y - pts[0, 1])
    i = int(np.lexsort((dist, -clear))[0])  # largest clearance, then nearest to here
    return ParkPoint(float(X[i]), float(Y[i]), float(clear[i]))


class LineRef:
    """A reference that moves from ``start`` to ``end`` along a straight line at ``speed_m_s`` from mission time
    ``t0_s`` on, then stays (velocity feed-forward while moving; no acceleration feed-forward). A step of the
    setpoint by metres would ask the position level for more than the thrust bounds give."""

    is_setpoint = False

    def __init__(self, start: tuple[float, float], end: tuple[float, float], t0_s: float, speed_m_s: float) -> None:
        if speed_m_s <= 0.0:
            raise ValueError(f"speed_m_s must be positive, got {speed_m_s}")
        self.start, self.end, self.t0_s, self.speed_m_s = start, end, t0_s, speed_m_s
        dx, dy = end[0] - start[0], end[1] - start[1]
        self.length_m = float(np.hypot(dx, dy))
        self._u = (dx / self.length_m, dy / self.length_m) if self.length_m > 0.0 else (0.0, 0.0)

    def sample(self, t_s: float) -> RefSample:
        s = min(max(t_s - self.t0_s, 0.0) * self.speed_m_s, self.length_m)
        v = self.speed_m_s if (t_s >= self.t0_s and s < self.length_m) else 0.0
        ux, uy = self._u
        return RefSample((self.start[0] + s * ux, self.start[1] + s * uy), (v * ux, v * uy), (0.0, 0.0), (0.0, 0.0))
