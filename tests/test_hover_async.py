"""The hover-thrust estimate on PX4-like telemetry: position samples stamped apart from the attitude (fed at
their own times), and motors that lag the command (windows of changing thrust left out)."""

import math

import numpy as np
import pytest

from companion.estimation.hover import HoverEstimatorConfig, HoverThrustEstimator


def _lagged_flight(est, s_true=20.0, tau=0.05, seconds=8.0, dt=0.01, pos_offset_s=0.006, seed=3, steps_at=()):
    """A vertical 1 kg plant whose thrust follows the command with a first-order lag tau; the command is
    hover plus small sine, with thrust steps at ``steps_at`` (a take-off-like transient). The estimator is
    fed at the position samples' own times (``pos_offset_s`` before the attitude's), as the runtime does."""
    rng = np.random.default_rng(seed)
    h = 9.81 / s_true
    v, f = 0.0, h * s_true
    cmds = []
    t = 0.0
    sub = 10
    for i in range(int(seconds / dt)):
        u = h + 0.01 * math.sin(1.5 * t)
        for t_step in steps_at:
            if t_step <= t < t_step + 0.3:
                u = 1.0 if t < t_step + 0.15 else 0.1
        for _ in range(sub):  # the plant, finer than the samples
            f += (u * s_true - f) * (dt / sub) / tau
            v += (f - 9.81) * dt / sub
            t += dt / sub
        cmds.append((t, u))
        t_pos = t - pos_offset_s
        # the sample of time t_pos (v then, to first order), the command that was flown at t_pos
        u_pos = cmds[-2][1] if len(cmds) > 1 and t_pos < cmds[-1][0] else u
        est.add(t_pos, v - (f - 9.81) * pos_offset_s + rng.normal(0, 0.02), 1.0, u_pos)
    return h


def test_fed_at_the_position_samples_own_times_it_converges():
    est = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 9.81 / 0.45))  # prior 0.45, truth 0.4905
    h = _lagged_flight(est)
    assert est.updates > 50
    assert est.hover_thrust == pytest.approx(h, rel=0.02)


def test_thrust_transients_bias_the_estimate_unless_the_motor_lag_is_modelled():
    """Full-thrust steps with motors that lag 50 ms: the commanded thrust is not what is flown. Without the
    lag in the model the estimate is pulled off; with it it stays right (and the lag-free case is unchanged)."""
    h = 9.81 / 20.0
    plain = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 20.0, gate_chi2=1e9))
    lagged = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 20.0, gate_chi2=1e9, motor_tau_s=0.05))
    steps = (1.0, 2.0, 3.0, 4.0)
    _lagged_flight(plain, seconds=4.5, steps_at=steps)
    _lagged_flight(lagged, seconds=4.5, steps_at=steps)
    assert plain.updates == lagged.updates > 30
    assert abs(lagged.hover_thrust - h) < 0.004
    assert abs(plain.hover_thrust - h) > 3 * abs(lagged.hover_thrust - h)


def test_lag_model_is_the_first_order_response():
    """The mean c over an interval from a lagged start, against a fine numerical integration."""
    est = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 20.0, motor_tau_s=0.05))
    est._c_lag = 0.2
    got = est._flown(0.9, 0.03)
    c, acc, n = 0.2, 0.0, 30000
    for _ in range(n):
        c += (0.9 - c) * (0.03 / n) / 0.05
        acc += c / n
    assert got == pytest.approx(acc, rel=1e-4)
    assert est._c_lag == pytest.approx(c, rel=1e-4)
    assert HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 20.0))._flown(0.9, 0.03) == 0.9


def _drag_flight(est, v_want, s_true=20.0, k_drag=1.0, dt=0.01, seconds=3.0, seed=4):
    """A 1 kg vertical plant with linear drag D = -k v (PX4 SIH: SIH_KDV) flown to v_want from rest (the command
    holds m g + k v against the drag); no noise in the plant, 2 cm/s on the samples."""
    rng = np.random.default_rng(seed)
    v, t = 0.0, 0.0
    sub = 10
    for _ in range(int(seconds / dt)):
        u = min(max((9.81 + k_drag * v_want + 5.0 * (v_want - v)) / s_true, 0.0), 1.0)
        est.add(t, v + rng.normal(0, 0.02), 1.0, u)  # the sample at t and the command flown from t on
        for _ in range(sub):
            v += (u * s_true - 9.81 - k_drag * v) * dt / sub
            t += dt / sub


def _est(drag=0.0):
    return HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 20.0, gate_chi2=1e9, drag_n_per_m_s=drag))


def test_linear_drag_biases_the_scale_unless_it_is_modelled():
    """Climbing at 2 m/s against 2 N of drag: the drag-free model reads the thrust that holds the climb as a
    smaller scale (m g / (m g + k v) of the truth: 16.6 N of 20 N); descending at 1 m/s the drag lifts and the
    scale reads larger; with the drag in the model the estimate is the truth in both. A sign error in the drag
    term doubles the bias instead of removing it."""
    for v_want, want_plain in ((2.0, 20.0 * 9.81 / (9.81 + 2.0)), (-1.0, 20.0 * 9.81 / (9.81 - 1.0))):
        plain, drag = _est(), _est(1.0)
        _drag_flight(plain, v_want)
        _drag_flight(drag, v_want)
        assert drag.updates == plain.updates > 20
        assert drag.scale_n == pytest.approx(20.0, rel=0.01), v_want
        assert plain.scale_n == pytest.approx(want_plain, rel=0.03), v_want
    # no drag in the plant: coefficient 0 is exact, and a coefficient the vehicle does not have biases it
    exact, wrong = _est(), _est(1.0)
    _drag_flight(exact, 2.0, k_drag=0.0)
    _drag_flight(wrong, 2.0, k_drag=0.0)
    assert exact.scale_n == pytest.approx(20.0, rel=0.01)
    assert wrong.scale_n > 20.0 * 1.1
