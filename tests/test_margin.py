"""The measurement-robust margin from the autopilot's reported position accuracy."""

import math

import pytest

from companion.estimation.margin import AccuracyMargin, MarginConfig


def test_off_by_default_and_before_any_report():
    m = AccuracyMargin(MarginConfig())
    assert m.at(0.0) == (0.0, 0.0) and m.at(1.0) == (0.0, 0.0)
    m.report(0.5, 0.5)
    assert m.at(2.0)[0] == 0.0  # k = 0


def test_follows_k_sigma_at_a_bounded_rate_and_reports_the_rate():
    m = AccuracyMargin(MarginConfig(sigma_factor=2.0, max_rate_m_s=0.2))
    m.at(0.0)
    m.report(0.3, 0.4)  # hypot 0.5 -> target 1.0 m
    assert m.target_m == pytest.approx(1.0)
    v, r = m.at(1.0)
    assert v == pytest.approx(0.2) and r == pytest.approx(0.2)  # rate-limited, and the rate is the radius rate
    v, r = m.at(10.0)
    assert v == pytest.approx(1.0) and r == pytest.approx((1.0 - 0.2) / 9.0)
    v, r = m.at(11.0)
    assert v == pytest.approx(1.0) and r == 0.0
    m.report(0.0, 0.0)  # shrinks as slowly
    v, r = m.at(12.0)
    assert v == pytest.approx(0.8) and r == pytest.approx(-0.2)
    # finite differences of the margin agree with the reported rate
    a, _ = m.at(12.5)
    b, rb = m.at(13.0)
    assert (b - a) / 0.5 == pytest.approx(rb)


def test_bad_reports_are_counted_and_ignored_and_the_cap_holds():
    m = AccuracyMargin(MarginConfig(sigma_factor=3.0, max_rate_m_s=10.0, max_margin_m=1.5))
    assert not m.report(float("nan"), 0.1) and not m.report(-0.1, 0.1)
    assert m.rejected == 2 and m.target_m == 0.0
    m.report(5.0, 5.0)
    m.at(0.0)
    assert m.at(1.0)[0] == pytest.approx(1.5)
    with pytest.raises(ValueError):
        AccuracyMargin(MarginConfig(sigma_factor=-1.0))
    assert math.isfinite(m.at(2.0)[1])


def test_mission_start_takes_the_target_at_once_then_the_rate_bound_holds():
    m = AccuracyMargin(MarginConfig(sigma_factor=2.0, max_rate_m_s=0.2))
    m.report(0.3, 0.4)  # before the mission: target 1.0 m
    assert m.start(5.0) == pytest.approx(1.0)
    assert m.at(5.0) == (pytest.approx(1.0), 0.0) and m.at(5.5) == (pytest.approx(1.0), 0.0)
    m.report(0.6, 0.8)  # target 2.0 m: followed at 0.2 m/s from here on
    v, r = m.at(6.5)
    assert v == pytest.approx(1.2) and r == pytest.approx(0.2)
    assert m.max_margin_seen_m == pytest.approx(1.2)
    # no report before the start: 0, and the first one is ramped to
    m2 = AccuracyMargin(MarginConfig(sigma_factor=2.0, max_rate_m_s=0.2))
    assert m2.start(0.0) == 0.0
    m2.report(0.3, 0.4)
    assert m2.at(1.0)[0] == pytest.approx(0.2)


def test_the_loop_widens_the_barriers_by_the_whole_margin_from_mission_start(tmp_path):
    from test_fly_loop import _period, _runner, _start

    from companion.estimation.margin import AccuracyMargin

    r, link, sc, clock = _runner(tmp_path)  # scenario (c): the mover, radius 0.5 m
    r.margin = AccuracyMargin(MarginConfig(sigma_factor=2.0, max_rate_m_s=0.2))
    r.on_estimator_status(0.3, 0.4)  # PX4's ESTIMATOR_STATUS before the mission: 2 sigma = 1.0 m
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    assert r.mission_t0_ms == T
    (ob,) = r._obstacle_states(0.004, r._vt(T + 4))
    assert ob.radius_m == pytest.approx(0.5 + 1.0) and ob.radius_rate_m_s == pytest.approx(0.0)
