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
