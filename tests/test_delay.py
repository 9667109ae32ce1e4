"""Dead-time compensation: the round-trip estimate and the prediction across it (companion/estimation/delay.py),
and the loop using them (FlightRunner with a recording link)."""

from __future__ import annotations

import math

import pytest

from companion.estimation.delay import InputSchedule, RoundTripEstimator
from companion.model.dynamics import rk4_step_tuple
from companion.model.params import ModelParams

P = ModelParams()


def test_round_trip_is_the_median_in_whole_periods_and_capped():
    r = RoundTripEstimator(0.004, 0.1, window=5)
    assert r.periods == 0 and r.round_trip_s == 0.0
    for d in (0.040, 0.041, 0.039, 0.300, 0.040):  # one outlier does not move the median
        assert r.add(d)
    assert r.round_trip_s == pytest.approx(0.040) and r.periods == 10
    assert not r.add(-0.001) and not r.add(5.0) and r.rejected == 2
    for _ in range(5):
        r.add(0.5)
    assert r.round_trip_s == 0.5 and r.periods == 25  # capped at max_delay_s = 0.1 s
    small = RoundTripEstimator(0.004, 0.1)
    small.add(0.0007)  # loopback, real time: below half a period, nothing to compensate
    assert small.periods == 0
    small.add(0.0021)
    small.add(0.0023)
    assert small.periods == 1


def test_schedule_lookup_and_monotonic_times():
    s = InputSchedule((9.81, 0.0), horizon_s=1.0)
    assert s.at(0.0) == (9.81, 0.0)  # nothing recorded yet: the default (hover)
    assert s.add(1.0, 10.0, 1.0) == 1.0
    assert s.add(1.004, 11.0, 2.0) == 1.004
    assert s.at(0.999) == (9.81, 0.0) and s.at(1.0) == (10.0, 1.0) and s.at(1.002) == (10.0, 1.0)
    assert s.at(5.0) == (11.0, 2.0)
    # a shrinking delay cannot schedule an input before the last one: it replaces it at the last time
    assert s.add(1.002, 12.0, 3.0) == 1.004
    assert s.at(1.004) == (12.0, 3.0)
    # the normalised command rides along (the hover-thrust estimate needs the one flown at t)
    c = InputSchedule((9.81, 0.0), horizon_s=1.0, default_command=0.25)
    c.add(1.0, 10.0, 0.0, 0.3)
    c.add(1.004, 11.0, 0.0, 0.31)
    assert c.command_at(0.5) == 0.25 and c.command_at(1.002) == 0.3 and c.command_at(2.0) == 0.31


def _fine_rk4(x, pieces, P, sub=100):
    """Reference: RK4 in steps of 1/sub of each (duration, F, M) piece."""
    for h, F, M in pieces:
        for _ in range(sub):
            x = rk4_step_tuple(x, F, M, h / sub, P)
    return x


def test_prediction_matches_a_fine_rk4_with_the_scheduled_inputs():
    s = InputSchedule((9.81, 0.0), horizon_s=1.0)
    dt = 0.004
    rng = __import__("numpy").random.default_rng(2)
    inputs = [(float(rng.uniform(2, 30)), float(rng.uniform(-15, 15))) for _ in range(25)]
    for k, (F, M) in enumerate(inputs):
        s.add(10.0 + k * dt, F, M)
    x0 = (0.1, 2.0, 0.2, 0.5, -0.3, 0.4)
    got = s.predict(x0, 10.0, 10.0 + 25 * dt, dt, P)
    want = _fine_rk4(x0, [(dt, F, M) for F, M in inputs], P)
    assert got == pytest.approx(want, abs=2e-5)  # 100 ms ahead, inputs changing every period
    # inputs change between steps: the integration splits there
    s2 = InputSchedule((9.81, 0.0), horizon_s=1.0)
    s2.add(0.0, 12.0, 5.0)
    s2.add(0.002, 6.0, -5.0)
    got = s2.predict(x0, 0.0, 0.004, 0.004, P)
    assert got == pytest.approx(_fine_rk4(x0, [(0.002, 12.0, 5.0), (0.002, 6.0, -5.0)], P), abs=1e-6)
    # before the first scheduled input: the default
    s3 = InputSchedule((9.81, 2.0), horizon_s=1.0)
    s3.add(0.01, 0.0, 0.0)
    got = s3.predict(x0, 0.0, 0.02, 0.004, P)
    assert got == pytest.approx(_fine_rk4(x0, [(0.01, 9.81, 2.0), (0.01, 0.0, 0.0)], P), abs=1e-6)
    assert s2.predict(x0, 1.0, 1.0, 0.004, P) == x0  # zero horizon: unchanged


def test_attitude_is_integrated_exactly_for_a_constant_moment():
    s = InputSchedule((9.81, 1.0), horizon_s=1.0)
    x = s.predict((0.0, 0.0, 0.1, 0.0, 0.0, 0.5), 0.0, 0.1, 0.004, P)
    alpha = -1.0 / P.inertia_kg_m2  # J θ̈ = −M
    assert x[2] == pytest.approx(0.1 + 0.5 * 0.1 + 0.5 * alpha * 0.01, abs=1e-12)
    assert x[5] == pytest.approx(0.5 + alpha * 0.1, abs=1e-12)


def test_prediction_sign_against_free_fall():
    """No thrust for 0.1 s from rest: y falls by g t²/2 (a sign error in the horizon or the model fails this)."""
    s = InputSchedule((0.0, 0.0), horizon_s=1.0)
    x = s.predict((0.0, 5.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0.1, 0.004, P)
    assert x[1] == pytest.approx(5.0 - 0.5 * 9.81 * 0.01, abs=1e-9) and x[4] == pytest.approx(-0.981, abs=1e-9)
    assert math.isclose(x[0], 0.0, abs_tol=1e-12)
