import numpy as np
import pytest

from companion.lab.metrics import (
    reference_safe_mask,
    settle_time_s,
    tracking_error_median_where_safe_m,
    tracking_error_where_safe_m,
)


def test_settle_time_is_the_start_of_the_last_stay_within_tolerance():
    t = np.arange(0, 10, 0.5)
    err = np.where(t < 4.0, 1.0, 0.01)
    err[10] = 0.2  # t = 5.0: leaves the band once more
    assert settle_time_s(t, err, 0.05) == pytest.approx(5.5)


def test_settle_time_none_when_it_ends_outside():
    t = np.arange(0, 5, 1.0)
    assert settle_time_s(t, np.array([1, 0.01, 0.01, 0.01, 0.2]), 0.05) is None
    assert settle_time_s(t, np.full(5, 0.01), 0.05) == 0.0
    assert settle_time_s(np.array([]), np.array([]), 0.05) is None


def test_settle_time_nan_counts_as_outside():
    t = np.arange(0, 4, 1.0)
    assert settle_time_s(t, np.array([0.0, np.nan, 0.0, 0.0]), 0.05) == 2.0


def test_reference_safe_mask_needs_the_whole_window_clear():
    t = np.arange(0.0, 10.0, 0.01)
    # reference passes within 0.5 m of a unit disk at the origin for 5 <= t < 6, far otherwise
    ref = np.stack([np.full_like(t, 10.0), np.zeros_like(t)], axis=1)
    ref[(t >= 5.0) & (t < 6.0), 0] = 1.5
    centers = {"o": np.zeros((t.size, 2))}
    mask = reference_safe_mask(t, ref, centers, {"o": 1.0})
    assert not mask[t < 3.0].any()  # skipped start
    assert mask[(t > 3.0) & (t < 5.0)].all()
    assert not mask[(t >= 5.0) & (t < 8.0)].any()  # near, then 2 s of window
    assert mask[t > 8.01].all()
    err = np.where(mask, 0.01, 3.0)
    assert tracking_error_where_safe_m(err, mask) == pytest.approx(0.01)
    assert tracking_error_where_safe_m(err, np.zeros_like(mask)) is None


def test_median_where_safe_ignores_masked_samples():
    err = np.array([5.0, 0.01, 0.03, 0.02, 7.0])
    mask = np.array([False, True, True, True, False])
    assert tracking_error_median_where_safe_m(err, mask) == pytest.approx(0.02)
    assert tracking_error_median_where_safe_m(err, ~np.ones(5, bool)) is None
