"""The park end action's choice of a hand-over point (companion/control/park.py)."""

from __future__ import annotations

import math

import pytest

from companion.control.park import Disk, LineRef, park_point


def test_park_point_is_the_grid_point_farthest_from_every_disk():
    # one disk at the origin: the farthest point of the widened box around it is a corner
    p = park_point([(0.0, 0.0)], [Disk(0.0, 0.0, 1.0)], widen_m=1.0, step_m=0.5)
    assert abs(p.x_m) == pytest.approx(2.0) and abs(p.y_m) == pytest.approx(2.0)
    assert p.clearance_m == pytest.approx(math.hypot(2.0, 2.0) - 1.0)
    # brute force over the same grid agrees (a sign error in the clearance would pick the nearest point)
    disks = [Disk(1.0, 2.0, 0.5), Disk(-1.0, 0.0, 0.7), Disk(2.0, -1.0, 0.3)]
    p = park_point([(0.0, 0.0), (3.0, 3.0)], disks, widen_m=0.5, step_m=0.25)
    best = max(
        (min(math.hypot(x - d.x_m, y - d.y_m) - d.radius_m for d in disks), x, y)
        for x in [-2.2 + 0.25 * i for i in range(30)] for y in [-1.8 + 0.25 * j for j in range(30)]
        if -2.2 <= x <= 3.5 + 1e-9 and -1.8 <= y <= 3.5 + 1e-9
    )
    assert p.clearance_m == pytest.approx(best[0], abs=1e-9)


def test_park_point_respects_the_ground_and_prefers_the_nearest_of_equals():
    p = park_point([(0.0, 1.0)], [Disk(0.0, 0.0, 0.5)], widen_m=2.0, step_m=0.5, min_y_m=0.5)
    assert p.y_m >= 0.5
    q = park_point([(0.0, 0.0)], [], widen_m=1.0)  # nothing to avoid: stay where it is
    assert (q.x_m, q.y_m) == (0.0, 0.0) and q.clearance_m == math.inf
    with pytest.raises(ValueError):
        park_point([], [])


def test_a_ring_of_seen_positions_parks_outside_the_ring():
    """(c): the disk was seen all round a circle of radius 2.5; the park point is 2.5 m or more clear of it."""
    ring = [Disk(2.5 * math.cos(a), 2.5 * math.sin(a), 0.5) for a in [k * 0.05 for k in range(126)]]
    p = park_point([(2.5, 0.0)] + [(d.x_m, d.y_m) for d in ring], ring, min_y_m=-9.0)
    assert p.clearance_m > 2.0
    assert min(math.hypot(p.x_m - d.x_m, p.y_m - d.y_m) - d.radius_m for d in ring) == pytest.approx(p.clearance_m)


def test_line_reference_moves_at_its_speed_then_stays():
    r = LineRef((0.0, 0.0), (3.0, 4.0), t0_s=10.0, speed_m_s=1.0)
    assert r.sample(9.0).position_m == (0.0, 0.0) and r.sample(9.0).velocity_m_s == (0.0, 0.0)
    s = r.sample(12.5)
    assert s.position_m == pytest.approx((1.5, 2.0)) and s.velocity_m_s == pytest.approx((0.6, 0.8))
    e = r.sample(20.0)
    assert e.position_m == pytest.approx((3.0, 4.0)) and e.velocity_m_s == (0.0, 0.0)
    # finite difference of the position is the velocity feed-forward while moving
    h = 1e-6
    fd = [(a - b) / h for a, b in zip(r.sample(12.0 + h).position_m, r.sample(12.0).position_m)]
    assert fd == pytest.approx(list(r.sample(12.0).velocity_m_s), abs=1e-6)
    with pytest.raises(ValueError):
        LineRef((0, 0), (1, 1), 0.0, 0.0)
