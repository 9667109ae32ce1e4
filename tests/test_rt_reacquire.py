"""Reacquisition (companion/runtime/loop.py, _maybe_reacquire): a loop that missed part of the flight
re-initialises its estimate from the measurements instead of gating every sample until the divergence
watchdog aborts (issue 13: at cpu=2 without real-time priority, 'estimator diverged' after the companion was
starved at mission start while the vehicle flew on). A lone outlier is still refused."""

from __future__ import annotations

import math

import pytest

from companion.mavlink.telemetry import AttitudeSample, PositionSample
from test_fly_loop import _period, _runner, _start
from test_rt_loop import _poll

G = 9.81


def _moving(sc, t_s, a=(-G, -G)):
    """The bundled vehicle flying the neutral setpoint at (a)'s initial attitude (thrust horizontal): constant
    acceleration ``a`` from mission start (as measured in a starved run, truth.csv)."""
    x0 = sc.initial_state
    return (x0.x_m + 0.5 * a[0] * t_s**2, x0.y_m + 0.5 * a[1] * t_s**2, x0.theta_rad, a[0] * t_s, a[1] * t_s, 0.0)


def test_a_loop_starved_at_mission_start_reacquires_and_flies_on(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    # the first poll after OFFBOARD brings 46 periods (184 ms) of a vehicle that flew away from the held state
    _poll(r, [lambda k=k: _period(r, sc, T + 4 * k, state=_moving(sc, 0.004 * k), clock=clock) for k in range(47)])
    assert r.mission_t0_ms == T + 4 * 46 and r.abort is None
    assert r.ekf.counters.reacquisitions == 1
    meas = _moving(sc, 0.184)
    x = r.ekf.x
    assert abs(x[0] - meas[0]) < 1e-9 and abs(x[1] - meas[1]) < 1e-9 and abs(x[4] - meas[4]) < 1e-9
    # and it keeps fusing afterwards (the vehicle coasting at the velocity it had), never aborting
    v = meas[3:5]
    for k in range(1, 60):
        t = 0.004 * k
        st = (meas[0] + v[0] * t, meas[1] + v[1] * t, meas[2], v[0], v[1], 0.0)
        _poll(r, [lambda k=k, st=st: _period(r, sc, T + 4 * (46 + k), state=st, clock=clock)])
    assert r.abort is None
    c = r.ekf.counters
    assert c.position_updates > 40 and c.reacquisitions <= 2
    assert math.hypot(r.ekf.x[0] - st[0], r.ekf.x[1] - st[1]) < 0.05


def test_without_reacquisition_the_same_start_is_gated_until_the_watchdog_aborts(tmp_path, monkeypatch):
    """The failure the reacquisition answers (so that the test above cannot pass for another reason)."""
    import companion.runtime.loop as loop

    monkeypatch.setattr(loop.PeriodLoop, "_maybe_reacquire", lambda self, at_start=False: None)
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _poll(r, [lambda k=k: _period(r, sc, T + 4 * k, state=_moving(sc, 0.004 * k), clock=clock) for k in range(47)])
    for k in range(1, 400):
        _poll(r, [lambda k=k: _period(r, sc, T + 4 * (46 + k), state=_moving(sc, 0.004 * (46 + k)), clock=clock)])
        if r.abort is not None:
            break
    assert r.abort is not None and ("diverged" in r.abort[1] or "in a row" in r.abort[1])
    assert r.ekf.counters.gated_position > 10


def _steady(r, sc, clock, T, n):
    for k in range(n):
        _poll(r, [lambda k=k: _period(r, sc, T + 4 * k, clock=clock)])
    return T + 4 * n


def test_a_gap_the_prediction_got_wrong_is_reacquired_after_the_catch_up(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    T = _steady(r, sc, clock, T, 20)
    x0 = sc.initial_state
    jumped = (x0.x_m + 0.4, x0.y_m - 0.3, x0.theta_rad + 0.2, 1.5, -1.0, 2.0)
    c0 = r.catch_ups
    _poll(r, [lambda: _period(r, sc, T + 200, state=jumped, clock=clock)])  # 200 ms later, somewhere else
    assert r.catch_ups == c0 + 1 and r.ekf.counters.reacquisitions == 1 and r.abort is None
    assert r.ekf.x == pytest.approx([jumped[0], jumped[1], jumped[2], jumped[3], jumped[4], jumped[5]], abs=1e-9)
    assert r.ekf.covariance_diagonal()[0] == pytest.approx(r.ekf.cfg.position_sigma_m**2)


def test_outliers_in_steady_flight_are_refused_never_reacquired(tmp_path):
    """No lapse of the loop explains them: they stay refused, for the gate's own watchdog
    (test_fly_loop.test_consecutive_gated_measurements_abort)."""
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    T = _steady(r, sc, clock, T, 20)
    x0 = sc.initial_state
    far = (x0.x_m + 2.0, x0.y_m, x0.theta_rad, 0.0, 0.0, 0.0)
    gated0 = r.ekf.counters.gated_position
    for k in range(10):
        clock.t += 0.004
        _poll(r, [lambda k=k: (r.on_position(PositionSample(T + 4 * k, far[0], far[1], 0.0, 0.0), clock()),
                               r.on_attitude(AttitudeSample(T + 4 * k, x0.theta_rad, 0.0), clock(), 0))])
    assert r.ekf.counters.gated_position == gated0 + 10 and r.ekf.counters.reacquisitions == 0
    assert abs(r.ekf.x[0] - x0.x_m) < 0.05  # not flown on


def test_a_jump_the_vehicle_could_not_have_flown_in_the_gap_is_not_reacquired(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    T = _steady(r, sc, clock, T, 20)
    x0 = sc.initial_state
    # 5 m in 200 ms: more than a_max gap^2 = (40 N / 1 kg + g) 0.04 s^2 = 2 m
    teleported = (x0.x_m + 5.0, x0.y_m, x0.theta_rad, 0.0, 0.0, 0.0)
    _poll(r, [lambda: _period(r, sc, T + 200, state=teleported, clock=clock)])
    assert r.catch_ups >= 1 and r.ekf.counters.reacquisitions == 0 and r.reacquire_refused == 1
    assert abs(r.ekf.x[0] - x0.x_m) < 0.5
    # and the gate's watchdog then ends it, as for any persistent outlier
    k = 1
    while r.abort is None and k < 200:
        _poll(r, [lambda k=k: _period(r, sc, T + 200 + 4 * k, state=teleported, clock=clock)])
        k += 1
    assert r.abort is not None and ("in a row" in r.abort[1] or "diverged" in r.abort[1])


def test_reacquire_keeps_a_clock_fault_and_uses_the_measurement_noise():
    from companion.estimation.ekf import EkfConfig, PlanarEKF

    ekf = PlanarEKF(EkfConfig(mass_kg=1.0, inertia_kg_m2=0.01, gravity_m_s2=G))
    ekf.initialise(0.0, [0, 0, 0, 0, 0, 0])
    ekf.update_attitude(5.0, 0.0, 0.0)  # vehicle time jumped by 5 s: a fault
    assert not ekf.healthy(0.5, 0.3)[0]
    ekf.reacquire(5.0, [1, 2, 0.1, 0.3, 0.4, 0.5])
    assert not ekf.healthy(0.5, 0.3)[0] and "jumped" in ekf.healthy(0.5, 0.3)[1]
    cfg = ekf.cfg
    assert list(ekf.covariance_diagonal()) == pytest.approx(
        [cfg.position_sigma_m**2] * 2 + [cfg.angle_sigma_rad**2] + [cfg.velocity_sigma_m_s**2] * 2
        + [cfg.angle_rate_sigma_rad_s**2])
    assert list(ekf.x) == pytest.approx([1, 2, 0.1, 0.3, 0.4, 0.5]) and ekf.counters.reacquisitions == 1


class _BudgetLink:
    """A link whose poll reads at most ``budget`` queued arrivals (callables) and says when more wait."""

    def __init__(self, inner, budget=256):
        self.inner, self.budget, self.queue, self.backlog, self.polls = inner, budget, [], False, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def poll(self, timeout_s):
        self.polls += 1
        batch, self.queue = self.queue[:self.budget], self.queue[self.budget:]
        for arrive in batch:
            arrive()
        self.backlog = bool(self.queue)
        return len(batch)


def _starved_behind_junk(tmp_path, fresh: bool):
    """A started flight whose loop was starved 0.6 s while 1000 junk datagrams (and, if ``fresh``, the
    vehicle's newest period) queued up; then one _pump."""
    from companion.runtime.loop import FlightAbort

    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    T = _steady(r, sc, clock, T, 5)
    blink = _BudgetLink(link)
    r.link = blink
    r.watchdogs.arm()
    r.session.vehicle.heartbeat_wall_s = clock()
    clock.t += 0.6  # the loop got no CPU for 0.6 s; meanwhile a flood filled the socket
    blink.queue = [lambda: None] * 1000
    if fresh:  # and the vehicle's telemetry of just now waits behind the junk
        x0 = sc.initial_state
        blink.queue.append(lambda: r.on_position(PositionSample(T + 148, x0.x_m, x0.y_m, 0.0, 0.0), clock()))
        blink.queue.append(lambda: r.on_attitude(AttitudeSample(T + 148, x0.theta_rad, 0.0), clock(), 0))
    n = len(link.setpoints)
    try:
        r._pump(0.0)
    except FlightAbort:
        pass
    return r, link, n, blink


def test_a_starved_loop_reads_through_a_junk_backlog_before_judging_the_telemetry_stale(tmp_path):
    r, link, n, blink = _starved_behind_junk(tmp_path, fresh=True)
    assert r.abort is None and r.backlog_drains == 1 and blink.polls >= 4 and not blink.backlog
    assert [s[0] for s in link.setpoints[n:]] == [r._last_answered_ms]  # the fresh period, answered once


def test_a_silent_vehicle_behind_a_junk_backlog_is_still_judged_stale(tmp_path):
    r, link, n, blink = _starved_behind_junk(tmp_path, fresh=False)
    assert r.abort is not None and "telemetry stale: no ATTITUDE" in r.abort[1]
    assert len(link.setpoints) == n
