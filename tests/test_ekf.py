"""The planar EKF against truth trajectories generated in-test from the model (pure, no processes)."""

import math

import numpy as np
import pytest

from companion.estimation.ekf import EkfConfig, PlanarEKF, UpdateResult
from companion.model import ModelParams, jacobian, rk4_step_tuple
from companion.model.angles import wrap_angle_rad

M_KG, J_KG_M2, G = 1.0, 0.25, 9.81
MODEL = ModelParams(mass_kg=M_KG, inertia_kg_m2=J_KG_M2, gravity_m_s2=G)
# The bundled vehicle's default sensor noise (docs/interfaces.md), 1σ.
SIG_POS, SIG_VEL, SIG_ANG, SIG_RATE = 0.01, 0.02, 0.005, 0.02
DT_CTRL = 0.004
SUBSTEPS = 4  # truth integrated at 1 kHz


def _cfg(**kw) -> EkfConfig:
    return EkfConfig(mass_kg=M_KG, inertia_kg_m2=J_KG_M2, gravity_m_s2=G, **kw)


def _inputs(t: float, X: np.ndarray) -> tuple[float, float]:
    """A manoeuvre: a PD law on the truth flying a Lissajous figure (inputs known to the filter)."""
    pd = np.array([2.0 * math.sin(0.5 * t), 1.0 * math.sin(0.7 * t)])
    vd = np.array([1.0 * math.cos(0.5 * t), 0.7 * math.cos(0.7 * t)])
    ad = np.array([-0.5 * math.sin(0.5 * t), -0.49 * math.sin(0.7 * t)])
    T = M_KG * (ad + 4.0 * (pd - X[:2]) + 3.0 * (vd - X[3:5])) + np.array([0.0, M_KG * G])
    th_c = math.atan2(T[0], T[1])
    F = float(np.clip(T[0] * math.sin(X[2]) + T[1] * math.cos(X[2]), 0.0, 40.0))
    th_dd = 100.0 * wrap_angle_rad(th_c - X[2]) - 20.0 * X[5]
    M = float(np.clip(-J_KG_M2 * th_dd, -20.0, 20.0))
    return F, M


def _rk4(X, F, M, dt):
    return np.array(rk4_step_tuple(X.tolist(), F, M, dt, MODEL))


def _truth(duration_s: float, X0=(0.0, 0.0, 0.1, 0.5, 0.0, 0.0)):
    """(times, truth states, inputs held over each control period)."""
    n = int(round(duration_s / DT_CTRL))
    X = np.array(X0, dtype=float)
    ts, xs, us = [], [], []
    for k in range(n + 1):
        t = k * DT_CTRL
        ts.append(t)
        xs.append(X.copy())
        F, M = _inputs(t, X)
        us.append((F, M))
        for _ in range(SUBSTEPS):
            X = _rk4(X, F, M, DT_CTRL / SUBSTEPS)
    return np.array(ts), np.array(xs), us


def _fly(ekf: PlanarEKF, ts, xs, us, rng, outliers: set[int] = frozenset(), att_outliers: set[int] = frozenset()):
    est = []
    results = []
    ekf.initialise(0.0, xs[0] + rng.normal(0, [0.05, 0.05, 0.02, 0.1, 0.1, 0.1]))
    for k, t in enumerate(ts):
        X = xs[k]
        zp = X[[0, 1, 3, 4]] + rng.normal(0.0, [SIG_POS, SIG_POS, SIG_VEL, SIG_VEL])
        if k in outliers:
            zp = zp + np.array([1.0, -0.8, 0.0, 0.0])
        za = X[[2, 5]] + rng.normal(0.0, [SIG_ANG, SIG_RATE])
        if k in att_outliers:
            za = za + np.array([0.5, 0.0])
        if k > 0:
            results.append(ekf.update_position(t, *zp))
            results.append(ekf.update_attitude(t, za[0], za[1]))
        est.append(ekf.x)
        ekf.apply_input(t, *us[k])
    return np.array(est), results


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.mark.timeout(60)
def test_rms_errors_below_raw_measurement_noise_over_60_s_without_divergence():
    ts, xs, us = _truth(60.0)
    rng = np.random.default_rng(7)
    ekf = PlanarEKF(_cfg())
    est, results = _fly(ekf, ts, xs, us, rng)
    skip = 250  # the first second: initial error
    err = est[skip:] - xs[skip:]
    pos_err = np.hypot(err[:, 0], err[:, 1])
    ang_err = np.array([wrap_angle_rad(e) for e in err[:, 2]])
    # Per-axis RMS below the per-axis raw measurement noise, with margin.
    assert _rms(err[:, 0]) < 0.7 * SIG_POS and _rms(err[:, 1]) < 0.7 * SIG_POS, (_rms(err[:, 0]), _rms(err[:, 1]))
    assert _rms(ang_err) < 0.7 * SIG_ANG, _rms(ang_err)
    assert _rms(err[:, 3]) < SIG_VEL and _rms(err[:, 4]) < SIG_VEL
    assert _rms(err[:, 5]) < SIG_RATE
    # No divergence: the error stays bounded until the end and the covariance stays small and consistent.
    last = err[-2500:]
    assert np.max(np.abs(last[:, :2])) < 5 * SIG_POS
    ok, why = ekf.healthy(max_position_sigma_m=0.05, max_angle_sigma_rad=0.05)
    assert ok, why
    # Normalised estimation error squared on position ~ chi2(2): mean near 2 if P is honest.
    P_pos = np.diag(ekf.P)[:2]
    assert np.all(P_pos < SIG_POS**2)
    # The filter rejected (almost) nothing on clean data: the gate is not too tight.
    gated = sum(r is UpdateResult.GATED for r in results)
    assert gated <= 3, gated
    # Far better than the raw measurement: the track's position error vs a raw-sample error.
    assert float(np.mean(pos_err)) < float(np.mean(np.hypot(*rng.normal(0, SIG_POS, (2, 1000)))))


@pytest.mark.timeout(60)
def test_gating_rejects_injected_outliers_and_the_estimate_is_not_pulled():
    ts, xs, us = _truth(10.0)
    rng = np.random.default_rng(11)
    outliers = set(range(500, 2500, 97))
    att_outliers = set(range(600, 2400, 131))
    ekf = PlanarEKF(_cfg())
    est, _ = _fly(ekf, ts, xs, us, rng, outliers=outliers, att_outliers=att_outliers)
    assert ekf.counters.gated_position == len(outliers)
    assert ekf.counters.gated_attitude == len(att_outliers)
    err = est[250:] - xs[250:]
    gated_max = float(np.max(np.abs(err[:, :2])))
    assert gated_max < 5 * SIG_POS

    # Without gating (an enormous threshold) the same outliers do pull the estimate: the test can fail.
    rng = np.random.default_rng(11)
    ekf2 = PlanarEKF(_cfg(gate_chi2_position=1e12, gate_chi2_attitude=1e12))
    est2, _ = _fly(ekf2, ts, xs, us, rng, outliers=outliers, att_outliers=att_outliers)
    assert ekf2.counters.gated_position == 0
    ungated_max = float(np.max(np.abs(est2[250:, :2] - xs[250:, :2])))
    assert ungated_max > 4 * gated_max and ungated_max > SIG_POS, (ungated_max, gated_max)


def test_prediction_uses_the_applied_inputs():
    """Without measurements, the prediction follows the model under the recorded inputs (and not without)."""
    ekf = PlanarEKF(_cfg())
    X0 = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    ekf.initialise(0.0, X0)
    F, M = 12.0, -0.5
    ekf.apply_input(0.0, F, M)
    ekf.predict_to(0.2)
    X = X0.copy()
    for _ in range(200):
        X = _rk4(X, F, M, 0.001)
    assert np.allclose(ekf.x, X, atol=1e-6)
    # θ̈ = −M/J: with M < 0, θ̇ grows: a sign check.
    assert ekf.x[5] == pytest.approx(-M / J_KG_M2 * 0.2, rel=1e-6)
    # ẍ = F sinθ/m > 0 for θ > 0 (thrust tilted toward +x).
    assert ekf.x[3] > 0


def test_piecewise_inputs_switch_at_their_time():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6))
    ekf.apply_input(0.0, M_KG * G, 0.0)  # hover
    ekf.apply_input(0.1, M_KG * G + 2.0, 0.0)  # climb from 0.1 s
    ekf.predict_to(0.3)
    assert ekf.x[4] == pytest.approx(2.0 / M_KG * 0.2, rel=1e-9)


def test_kinematic_prediction_before_any_input():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.array([1.0, 2.0, -math.pi / 2, 0.5, -0.25, 0.0]))
    ekf.predict_to(0.4)
    assert ekf.x[:2] == pytest.approx([1.2, 1.9])
    assert ekf.x[3:5] == pytest.approx([0.5, -0.25])


def test_the_filter_takes_the_model():
    # the model given whole, or figure by figure (the runtime's way): the same ModelParams either way
    assert EkfConfig(model=MODEL).model == MODEL == _cfg().model
    assert EkfConfig(model=MODEL).mass_kg == M_KG
    assert PlanarEKF(EkfConfig(model=MODEL)).model is MODEL
    with pytest.raises(ValueError, match="missing: gravity_m_s2"):
        EkfConfig(mass_kg=1.0, inertia_kg_m2=0.25)
    with pytest.raises(ValueError, match="mass_kg = 2.0 differs from model.mass_kg = 1.0"):
        EkfConfig(mass_kg=2.0, model=MODEL)
    with pytest.raises(ValueError, match="mass_kg"):
        EkfConfig(mass_kg=-1.0, inertia_kg_m2=0.25, gravity_m_s2=G)


def test_out_of_order_and_duplicate_samples_are_dropped_and_counted():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6))
    assert ekf.update_position(0.008, 0.0, 0.0, 0.0, 0.0) is UpdateResult.ACCEPTED
    assert ekf.update_attitude(0.008, 0.0, 0.0) is UpdateResult.ACCEPTED  # same time, other type: fused
    assert ekf.update_position(0.008, 0.0, 0.0, 0.0, 0.0) is UpdateResult.DUPLICATE
    assert ekf.update_position(0.004, 0.0, 0.0, 0.0, 0.0) is UpdateResult.OUT_OF_ORDER
    assert ekf.update_attitude(0.004, 0.0, 0.0) is UpdateResult.OUT_OF_ORDER
    assert ekf.t_s == pytest.approx(0.008)
    assert ekf.counters.duplicates == 1 and ekf.counters.out_of_order == 2
    assert ekf.update_position(0.012, 0.0, 0.0, 0.0, 0.0) is UpdateResult.ACCEPTED
    assert ekf.update_position(0.016, float("nan"), 0.0, 0.0, 0.0) is UpdateResult.INVALID


def test_angle_innovation_wraps_across_pi():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.array([0.0, 0.0, math.pi - 0.002, 0.0, 0.0, 0.0]))
    # A measurement just across the wrap is 4 mrad away, not 2π: accepted, and the estimate stays near ±π.
    assert ekf.update_attitude(0.004, -math.pi + 0.002, 0.0) is UpdateResult.ACCEPTED
    assert abs(abs(ekf.x[2]) - math.pi) < 0.003


def test_health_reports_divergence():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6))
    assert ekf.healthy(0.5, 0.5)[0]
    ekf.predict_to(30.0)  # 30 s with no measurement: the covariance grows past any sane bound
    ok, why = ekf.healthy(0.5, 0.5)
    assert not ok and "exceeds" in why
    ekf.kf.x[0] = float("nan")
    assert not ekf.healthy(0.5, 0.5)[0]


def test_held_mode_averages_a_frozen_state_even_with_a_velocity():
    """Before mission start the vehicle holds its initial state (even moving at 2 m/s): the estimate
    converges on that state instead of integrating the velocity."""
    rng = np.random.default_rng(5)
    X = np.array([0.0, -3.0, math.pi / 2, 2.0, 0.0, 0.0])
    ekf = PlanarEKF(_cfg())
    ekf.set_held(True)
    ekf.initialise(0.0, X + rng.normal(0, [SIG_POS, SIG_POS, SIG_ANG, SIG_VEL, SIG_VEL, SIG_RATE]))
    for k in range(1, 251):
        t = k * DT_CTRL
        zp = X[[0, 1, 3, 4]] + rng.normal(0, [SIG_POS, SIG_POS, SIG_VEL, SIG_VEL])
        za = X[[2, 5]] + rng.normal(0, [SIG_ANG, SIG_RATE])
        assert ekf.update_position(t, *zp) is UpdateResult.ACCEPTED
        assert ekf.update_attitude(t, *za) is UpdateResult.ACCEPTED
    assert np.allclose(ekf.x, X, atol=[4 * SIG_POS / 15] * 2 + [4 * SIG_ANG / 15] + [4 * SIG_VEL / 15] * 2 + [4 * SIG_RATE / 15])
    # Then it moves: released, the same filter integrates the velocity.
    ekf.set_held(False)
    ekf.predict_to(1.0 + 0.1)
    assert ekf.x[0] == pytest.approx(X[0] + 2.0 * 0.1, abs=0.01)


def test_transition_jacobian_matches_the_series_of_the_continuous_jacobian():
    from companion.estimation.ekf import _transition_jacobian

    rng = np.random.default_rng(9)
    for _ in range(10):
        X = rng.normal(0, 1, 6)
        F = rng.uniform(0, 40)
        dt = rng.uniform(0.001, 0.01)
        model = ModelParams(mass_kg=rng.uniform(0.5, 3.0))  # a non-unit mass: 1/m is in the entries
        Ad = jacobian(X, F, model) * dt
        assert np.allclose(_transition_jacobian(X[2], F, model, dt), np.eye(6) + Ad + 0.5 * Ad @ Ad, rtol=0, atol=1e-15)


def test_gates_equal_the_mahalanobis_distance_of_the_innovation():
    rng = np.random.default_rng(4)
    ekf = PlanarEKF(_cfg())
    A = rng.normal(0, 0.05, (6, 6))
    ekf.initialise(0.0, rng.normal(0, 1, 6), A @ A.T + 1e-4 * np.eye(6))
    P, x = ekf.P, ekf.x
    zp = rng.normal(0, 1, 4)
    H = np.zeros((4, 6))
    H[0, 0] = H[1, 1] = H[2, 3] = H[3, 4] = 1
    S = H @ P @ H.T + np.diag([SIG_POS**2] * 2 + [SIG_VEL**2] * 2)
    y = zp - H @ x
    assert ekf._gate_position(zp) == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)
    za = (x[2] + 0.01, x[5] - 0.03)
    Ha = np.zeros((2, 6))
    Ha[0, 2] = Ha[1, 5] = 1
    Sa = Ha @ P @ Ha.T + np.diag([SIG_ANG**2, SIG_RATE**2])
    ya = np.array([0.01, -0.03])
    assert ekf._gate_attitude(*za) == pytest.approx(float(ya @ np.linalg.solve(Sa, ya)), rel=1e-9)


def test_prepared_prediction_equals_the_direct_one_and_is_discarded_when_stale():
    ts, xs, us = _truth(2.0)
    rng = np.random.default_rng(21)
    a, b = PlanarEKF(_cfg()), PlanarEKF(_cfg())
    for f in (a, b):
        f.initialise(0.0, xs[0])
    for k in range(1, len(ts)):
        t = ts[k]
        z = xs[k] + rng.normal(0, [SIG_POS, SIG_POS, SIG_ANG, SIG_VEL, SIG_VEL, SIG_RATE])
        for f in (a, b):
            f.apply_input(ts[k - 1], *us[k - 1])
        x0, P0 = a.x, a.P
        if k % 7 == 3:
            a.prepare(t + 0.004)  # the wrong time: must be discarded
        elif k % 11 == 5:
            a.prepare(t)
            a.apply_input(ts[k - 1], us[k - 1][0] + 1.0, us[k - 1][1])  # an input changed since: discarded
            b.apply_input(ts[k - 1], us[k - 1][0] + 1.0, us[k - 1][1])
        else:
            a.prepare(t)
        assert np.array_equal(x0, a.x) and np.array_equal(P0, a.P)  # prepare leaves the filter untouched
        for f in (a, b):
            f.update_position(t, z[0], z[1], z[3], z[4])
            f.update_attitude(t, z[2], z[5])
        assert np.allclose(a.x, b.x, rtol=0, atol=1e-12) and np.allclose(a.P, b.P, rtol=0, atol=1e-15)


@pytest.mark.timeout(60)
def test_plant_model_mismatch_does_not_break_the_filter(monkeypatch):
    """The bundled vehicle may differ from the nominal model (mass, inertia, thrust scale): the filter's
    process noise absorbs it; errors stay below the raw measurement noise and nothing is gated."""
    import test_ekf as me

    def rk4_mismatched(X, F, M, dt, m=1.1, J=0.27, g=G, thrust_scale=0.95):
        plant = ModelParams(mass_kg=m, inertia_kg_m2=J, gravity_m_s2=g)
        return np.array(rk4_step_tuple(X.tolist(), F * thrust_scale, M, dt, plant))

    _, xs_nom, _ = me._truth(1.0)
    monkeypatch.setattr(me, "_rk4", rk4_mismatched)
    ts, xs, us = me._truth(30.0)
    assert not np.allclose(xs[:250], xs_nom[:250])  # the truth really is a different plant
    ekf = PlanarEKF(_cfg())
    est, _ = _fly(ekf, ts, xs, us, np.random.default_rng(8))
    err = est[250:] - xs[250:]
    assert _rms(err[:, 0]) < 0.7 * SIG_POS and _rms(err[:, 1]) < 0.7 * SIG_POS
    assert _rms(np.array([wrap_angle_rad(e) for e in err[:, 2]])) < 0.7 * SIG_ANG
    assert ekf.counters.gated_position + ekf.counters.gated_attitude <= 3
    assert ekf.healthy(0.05, 0.05)[0]


def test_a_vehicle_clock_jump_is_refused_and_marks_the_filter_unhealthy():
    from companion.estimation.ekf import EkfConfig, PlanarEKF, UpdateResult

    ekf = PlanarEKF(EkfConfig(mass_kg=1.0, inertia_kg_m2=0.25, gravity_m_s2=9.81))
    ekf.initialise(10.0, np.zeros(6))
    assert ekf.update_position(10.004, 0.0, 0.0, 0.0, 0.0) is UpdateResult.ACCEPTED
    assert ekf.healthy(0.5, 0.3)[0]
    before = ekf.x
    # far ahead: refused at once (no integration across the gap), counted, and the filter is no longer trusted
    assert ekf.update_attitude(10.004 + 1000.0, 0.0, 0.0) is UpdateResult.INVALID
    assert ekf.counters.time_jumps == 1
    ok, why = ekf.healthy(0.5, 0.3)
    assert not ok and "jumped" in why
    assert np.array_equal(ekf.x, before)
    # far behind (a reboot): refused too
    assert ekf.update_position(0.5, 0.0, 0.0, 0.0, 0.0) is UpdateResult.INVALID
    assert ekf.counters.time_jumps == 2
    # within the allowed gap: an ordinary sample
    ekf.initialise(20.0, np.zeros(6))
    assert ekf.healthy(0.5, 0.3)[0]
    assert ekf.update_position(20.5, 0.0, 0.0, 0.0, 0.0) is UpdateResult.ACCEPTED


@pytest.mark.parametrize("i", range(6))
def test_health_reports_a_negative_variance_on_any_diagonal_entry(i):
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6))
    P = np.diag([1e-4] * 6)
    P[i, i] = -1e-9
    ekf.kf.P = P
    ok, why = ekf.healthy(0.5, 0.5)
    assert not ok and "negative diagonal entry" in why and "-1e-09" in why


def test_health_checks_position_and_angle_sigma_bounds():
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6), np.diag([0.04, 0.09, 0.01, 1.0, 1.0, 1.0]))
    assert ekf.healthy(0.31, 0.11) == (True, "")
    ok, why = ekf.healthy(0.29, 0.11)  # y: 1-sigma 0.3 m
    assert not ok and "position 1-sigma 0.3 m" in why
    ok, why = ekf.healthy(0.31, 0.09)  # theta: 0.1 rad
    assert not ok and "angle 1-sigma 0.1 rad" in why


def test_each_measurement_kind_counts_its_own_gated_run():
    """A gated ATTITUDE neither ends nor extends the position's run of gated samples, and vice versa."""
    ekf = PlanarEKF(_cfg())
    ekf.initialise(0.0, np.zeros(6), np.eye(6) * 1e-4)
    c = ekf.counters
    for k in range(1, 6):  # attitude 1 rad off (gated), position on the estimate (accepted)
        assert ekf.update_position(0.01 * k, 0.0, 0.0, 0.0, 0.0) is UpdateResult.ACCEPTED
        assert ekf.update_attitude(0.01 * k, 1.0, 0.0) is UpdateResult.GATED
    assert (c.consecutive_gated_attitude, c.consecutive_gated_position) == (5, 0)
    for k in range(6, 9):  # now position 5 m off (gated) and attitude on the estimate (accepted)
        assert ekf.update_position(0.01 * k, 5.0, 0.0, 0.0, 0.0) is UpdateResult.GATED
        assert ekf.update_attitude(0.01 * k, 0.0, 0.0) is UpdateResult.ACCEPTED
    assert (c.consecutive_gated_attitude, c.consecutive_gated_position) == (0, 3)
    assert ekf.update_attitude(0.09, 1.0, 0.0) is UpdateResult.GATED  # both runs at once
    assert (c.consecutive_gated_attitude, c.consecutive_gated_position) == (1, 3)
    ekf.reacquire(0.1, np.zeros(6))  # a re-initialisation from measurements ends both
    assert (c.consecutive_gated_attitude, c.consecutive_gated_position) == (0, 0)
    assert (c.gated_attitude, c.gated_position) == (6, 3)
