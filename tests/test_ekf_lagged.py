"""Position samples that arrive older than the filter's time (PX4 stamps LOCAL_POSITION_NED and ATTITUDE
independently): shifted to the filter's time with the model and fused, instead of dropped."""

import dataclasses
import math

import numpy as np
import pytest

from companion.estimation.ekf import EkfConfig, IVX, IVY, IX, IY, PlanarEKF, UpdateResult

M, J, G = 1.0, 0.025, 9.81
CFG = EkfConfig(mass_kg=M, inertia_kg_m2=J, gravity_m_s2=G, position_sigma_m=0.01, velocity_sigma_m_s=0.02,
                max_position_lag_s=0.03)


def _truth(t, F, th, v0=(1.5, -0.4), p0=(0.0, 3.0)):
    """Constant thrust F at constant pitch th: constant acceleration."""
    ax, ay = F * math.sin(th) / M, F * math.cos(th) / M - G
    return (p0[0] + v0[0] * t + 0.5 * ax * t * t, p0[1] + v0[1] * t + 0.5 * ay * t * t, v0[0] + ax * t,
            v0[1] + ay * t)


def _fly(cfg, lag_s, F=12.0, th=0.3, steps=200, period=0.01):
    """Attitude at k·period drives the filter time; the position of time k·period − lag arrives after it."""
    ekf = PlanarEKF(cfg)
    x0 = np.array([*_truth(0.0, F, th)[:2], th, *_truth(0.0, F, th)[2:], 0.0])
    ekf.initialise(0.0, x0)
    ekf.apply_input(0.0, F, 0.0)
    results = []
    errs = []
    for k in range(1, steps + 1):
        t = k * period
        ekf.update_attitude(t, th, 0.0)
        tp = t - lag_s
        results.append(ekf.update_position(tp, *_truth(tp, F, th)))
        x = ekf.x
        errs.append(np.abs(np.array([x[IX], x[IY], x[IVX], x[IVY]]) - np.array(_truth(ekf.t_s, F, th))))
    return ekf, results, np.array(errs)


def test_lag_zero_keeps_dropping_out_of_order_samples():
    ekf, results, _ = _fly(dataclasses.replace(CFG, max_position_lag_s=0.0), lag_s=0.006)
    assert all(r is UpdateResult.OUT_OF_ORDER for r in results)
    assert ekf.counters.out_of_order == 200 and ekf.counters.lagged_position_updates == 0


def test_lagged_samples_are_fused_and_the_estimate_is_at_the_filter_time():
    ekf, results, errs = _fly(CFG, lag_s=0.006)
    assert all(r is UpdateResult.ACCEPTED for r in results)
    assert ekf.counters.lagged_position_updates == 200 and ekf.counters.out_of_order == 0
    # the truth at the filter's time: a sample fused without the shift would sit v Δ ≈ 1 cm and a Δ ≈ 4 cm/s
    # behind it; the shifted one is exact for this constant acceleration
    assert errs[-50:, :2].max() < 1e-3 and errs[-50:, 2:].max() < 5e-3


def test_the_shift_has_the_right_sign():
    """The same lagged samples fused as if they were of the filter's time (what the shift corrects)."""
    ekf, _, errs_shifted = _fly(CFG, lag_s=0.008)
    # unshifted: pretend the samples are current by stamping them with the filter's time
    ekf2 = PlanarEKF(CFG)
    F, th = 12.0, 0.3
    x0 = np.array([*_truth(0.0, F, th)[:2], th, *_truth(0.0, F, th)[2:], 0.0])
    ekf2.initialise(0.0, x0)
    ekf2.apply_input(0.0, F, 0.0)
    errs = []
    for k in range(1, 201):
        t = k * 0.01
        ekf2.update_attitude(t, th, 0.0)
        r = ekf2.update_position(t + 1e-6, *_truth(t - 0.008, F, th))
        x = ekf2.x
        errs.append(abs(x[IX] - _truth(ekf2.t_s, F, th)[0]))
    assert np.mean(errs[-50:]) > 5 * errs_shifted[-50:, 0].mean()


def test_older_than_the_window_or_than_the_last_position_is_dropped():
    ekf = PlanarEKF(CFG)
    ekf.initialise(0.0, np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0]))
    assert ekf.update_attitude(0.1, 0.0, 0.0) is UpdateResult.ACCEPTED
    assert ekf.update_position(0.05, 0.0, 3.0, 0.0, 0.0) is UpdateResult.OUT_OF_ORDER  # 50 ms > 30 ms
    assert ekf.update_position(0.09, 0.0, 3.0, 0.0, 0.0) is UpdateResult.ACCEPTED  # lagged 10 ms
    assert ekf.update_position(0.09, 0.0, 3.0, 0.0, 0.0) is UpdateResult.DUPLICATE
    assert ekf.update_position(0.085, 0.0, 3.0, 0.0, 0.0) is UpdateResult.OUT_OF_ORDER  # older than the last
    assert ekf.counters.lagged_position_updates == 1 and ekf.counters.out_of_order == 2


def test_a_lagged_outlier_is_gated():
    ekf = PlanarEKF(CFG)
    ekf.initialise(0.0, np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0]), np.eye(6) * 1e-4)
    ekf.update_attitude(0.1, 0.0, 0.0)
    assert ekf.update_position(0.095, 5.0, 3.0, 0.0, 0.0) is UpdateResult.GATED
    assert ekf.counters.gated_position == 1 and ekf.counters.lagged_position_updates == 0


def test_lagged_noise_covariance_grows_with_the_lag():
    """R' = T R Tᵀ + Q(Δ): one lagged update shrinks the covariance less than a current one."""
    P0 = np.diag([0.05**2] * 2 + [0.01] + [0.1**2] * 2 + [0.1])
    out = []
    for lag in (0.0, 0.02):
        ekf = PlanarEKF(CFG)
        ekf.initialise(0.0, np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0]), P0.copy())
        ekf.update_attitude(0.1, 0.0, 0.0)
        assert ekf.update_position(0.1 - lag, 0.0, 3.0, 0.0, 0.0) is UpdateResult.ACCEPTED
        out.append(ekf.P[IX, IX])
    assert out[1] > out[0] * 1.005
    assert ekf.P[IVY, IVY] == pytest.approx(ekf.P[IVX, IVX])
