"""The one angle wrap per side (companion/model/angles.py, sim_vehicle/frames.py): (−π, π], same on both."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.model.angles import wrap_angle_rad
from sim_vehicle.frames import wrap_angle_rad as vehicle_wrap_angle_rad

WRAPS = [pytest.param(wrap_angle_rad, id="companion"), pytest.param(vehicle_wrap_angle_rad, id="vehicle")]
PI = math.pi


@pytest.mark.parametrize("wrap", WRAPS)
def test_the_boundaries_pi_stays_pi_and_minus_pi_becomes_pi(wrap):
    assert wrap(PI) == PI
    assert wrap(-PI) == PI
    assert wrap(3 * PI) == pytest.approx(PI, abs=1e-15)
    assert wrap(-3 * PI) == pytest.approx(PI, abs=1e-15)
    assert wrap(0.0) == 0.0


@pytest.mark.parametrize("wrap", WRAPS)
def test_just_inside_and_just_outside_the_boundaries(wrap):
    below_pi = math.nextafter(PI, 0.0)
    assert wrap(below_pi) == pytest.approx(below_pi, abs=1e-15) and wrap(below_pi) > 0.0
    above_minus_pi = math.nextafter(-PI, 0.0)
    assert wrap(above_minus_pi) == pytest.approx(above_minus_pi, abs=1e-15) and wrap(above_minus_pi) < 0.0
    # across +π the angle comes back near −π, across −π near +π (a sign error would swap them)
    assert wrap(PI + 1e-3) == pytest.approx(-PI + 1e-3, abs=1e-12)
    assert wrap(-PI - 1e-3) == pytest.approx(PI - 1e-3, abs=1e-12)


@pytest.mark.parametrize("wrap", WRAPS)
def test_golden_values(wrap):
    assert wrap(1.5 * PI) == pytest.approx(-0.5 * PI, abs=1e-15)
    assert wrap(-1.5 * PI) == pytest.approx(0.5 * PI, abs=1e-15)
    assert wrap(-0.1) == pytest.approx(-0.1, abs=1e-15)
    assert wrap(2 * PI + 0.25) == pytest.approx(0.25, abs=1e-14)
    assert wrap(-100.0) == pytest.approx(-100.0 + 32 * PI, abs=1e-12)


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_in_range_a_whole_number_of_turns_away_and_both_sides_agree(a):
    w = wrap_angle_rad(a)
    assert -PI < w <= PI
    turns = (a - w) / (2 * PI)
    assert abs(turns - round(turns)) < 1e-9
    assert vehicle_wrap_angle_rad(a) == w
