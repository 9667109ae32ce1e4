"""The stop the companion brakes along when it gives up (companion/control/reference.py, StopRef)."""

from __future__ import annotations

import math

import pytest

from companion.control.reference import StopRef


def test_golden_values_and_the_deceleration_bound():
    r = StopRef(1.0, (2.0, 5.0), (3.0, -4.0), max_decel_m_s2=3.0)  # 5 m/s: tau = 5/3 s
    assert r.tau_s == pytest.approx(5.0 / 3.0)
    s0 = r.sample(1.0)
    assert s0.position_m == (2.0, 5.0) and s0.velocity_m_s == (3.0, -4.0)
    assert math.hypot(*s0.accel_m_s2) == pytest.approx(3.0)  # the largest deceleration, at the start
    s = r.sample(1.0 + r.tau_s)  # one time constant on: e^-1 of the speed, (1 - e^-1) v0 tau travelled
    assert s.velocity_m_s == pytest.approx((3.0 / math.e, -4.0 / math.e))
    assert s.position_m == pytest.approx((2.0 + 3.0 * r.tau_s * (1 - 1 / math.e), 5.0 - 4.0 * r.tau_s * (1 - 1 / math.e)))
    assert r.sample(0.0) == s0  # before t0: the start
    assert StopRef(0.0, (0, 0), (0.1, 0.0)).tau_s == 0.3  # slow: the shortest time constant


def test_derivatives_are_consistent_by_finite_differences():
    r = StopRef(0.0, (0.0, 3.0), (2.0, 1.0))
    h = 1e-6
    for t in (0.1, 0.5, 1.3):
        a, b = r.sample(t - h), r.sample(t + h)
        for i in range(2):
            assert (b.position_m[i] - a.position_m[i]) / (2 * h) == pytest.approx(r.sample(t).velocity_m_s[i], rel=1e-6)
            assert (b.velocity_m_s[i] - a.velocity_m_s[i]) / (2 * h) == pytest.approx(r.sample(t).accel_m_s2[i], rel=1e-6)
            assert (b.accel_m_s2[i] - a.accel_m_s2[i]) / (2 * h) == pytest.approx(r.sample(t).jerk_m_s3[i], rel=1e-6)
