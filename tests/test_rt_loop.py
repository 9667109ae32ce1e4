"""The deadline-driven loop (companion/runtime/loop.py) driven in-process: a backlog read in one poll is
answered once, with bounded estimator work; the rate-loop inverse uses the answer interval; the mission
starts only while the latest HEARTBEAT shows OFFBOARD; the watchdogs run on an injected clock."""

from __future__ import annotations

import dataclasses

import pytest

from companion.config.companion import load_companion_config
from companion.exit_codes import ExitCode
from companion.mavlink.telemetry import AttitudeSample, PositionSample
from companion.runtime.actuation import MAX_INTERVAL_PERIODS
from companion.runtime.watchdogs import Watchdogs
from test_fly_loop import HOLD, OFFBOARD, ROOT, FakeClock, _period, _runner, _start


def _poll(r, periods):
    """What _pump does around link.poll, with ``periods`` (callables) arriving inside that one poll."""
    r._in_poll = True
    for p in periods:
        p()
    r._in_poll = False
    r._flush_answer()


def test_a_backlog_in_one_poll_is_one_answer_one_catch_up_and_bounded_estimator_work(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    for k in range(3):
        _period(r, sc, T + 4 * k, clock=clock)
    n_sp, n_rows = len(link.setpoints), len(r.steplog.rows)
    preds0 = r.ekf.counters.predictions
    c = r.ekf.counters
    fused = lambda: (c.position_updates + c.gated_position, c.attitude_updates + c.gated_attitude)  # noqa: E731
    pos0, att0 = fused()
    first = T + 4 * 3
    _poll(r, [lambda k=k: _period(r, sc, first + 4 * k, clock=clock) for k in range(50)])  # 200 ms of backlog
    newest = first + 4 * 49
    assert [s[0] for s in link.setpoints[n_sp:]] == [newest] and len(r.steplog.rows) == n_rows + 1
    assert r.skipped_stale == 49 and r.skipped_samples >= 2 * 49
    assert r.catch_ups == 1  # before the newest position; its ATTITUDE has the same time: no gap left
    # only the newest pair was fused, and the gap was predicted in a few steps, not 50 periods of sub-steps
    assert (fused()[0] - pos0, fused()[1] - att0) == (1, 1)
    assert r.ekf.counters.predictions - preds0 <= 2 * 4 + 2
    assert r.ekf.t_s == pytest.approx(newest / 1000.0)
    row = dict(zip(r.steplog.columns, r.steplog.rows[-1]))
    assert row["time_boot_ms"] == newest and r.abort is None


def test_keeping_up_never_catches_up_and_answers_every_period(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    n = len(link.setpoints)
    for k in range(20):
        _poll(r, [lambda k=k: _period(r, sc, T + 4 * k, clock=clock)])
    assert [s[0] for s in link.setpoints[n:]] == [T + 4 * k for k in range(20)]
    assert r.catch_ups == 0 and r.skipped_stale == 0 and r.actuator.intervals[1] == 20


def test_the_rate_loop_inverse_uses_the_answer_interval(tmp_path):
    """Answering every second period (a pipelining vehicle, or a loop at half rate), the setpoint is held two
    periods: the inverse integrates the vehicle's rate loop over 2 T, not T."""
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    for k in range(1, 6):
        _period(r, sc, T + 8 * k, clock=clock)  # every other period
    assert r.actuator.intervals[2] == 5
    inv2 = r.actuator.inverses[2]
    assert inv2.period_s == pytest.approx(2 * r.cfg.period_s)
    for row, sp in zip(r.steplog.rows[-5:], link.setpoints[-5:]):
        d = dict(zip(r.steplog.columns, row))
        q = -d["est_theta_rate_rad_s"]
        assert sp[2] == pytest.approx(inv2.pitch_rate_setpoint(q, d["moment_nm"]))
        if abs(d["moment_nm"]) > 1e-3:
            assert sp[2] != pytest.approx(r.rate_inverse.pitch_rate_setpoint(q, d["moment_nm"]))
    # a long gap is not a rate: capped
    assert r.actuator.interval_periods(400, 4) == MAX_INTERVAL_PERIODS and r.actuator.interval_periods(None, 4) == 1


def test_the_mission_starts_only_while_the_latest_heartbeat_shows_offboard(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = 1000
    for k in range(10):
        _period(r, sc, T + 4 * k, clock=clock)
    r._offboard_commanded = True
    r.on_heartbeat(OFFBOARD, clock())
    r.on_heartbeat(dataclasses.replace(HOLD, armed=True, main_mode=4, sub_mode=6), clock())  # failsafe: AUTO.LAND
    _period(r, sc, T + 40, clock=clock)
    assert r.mission_t0_ms is None  # never "started" in a land mode
    assert r.abort is not None and r.abort[0] == ExitCode.WATCHDOG and "before mission start" in r.abort[1]


def test_offboard_confirmed_by_the_latest_heartbeat_starts_the_mission(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)  # HOLD, then OFFBOARD
    _period(r, sc, T, clock=clock)
    assert r.mission_t0_ms == T and r.abort is None


def test_watchdogs_run_on_the_injected_clock_at_their_own_cadence():
    cfg = load_companion_config(ROOT / "config" / "companion.yaml").watchdog
    clock = FakeClock()
    w = Watchdogs(cfg, clock, check_every_s=0.004)
    w.attitude.seen(100, clock())
    w.position.seen(100, clock())
    assert w.check(clock()) is None and w.checks == 0  # not armed before the streams are established
    w.arm()
    assert w.check(clock()) is None and w.checks == 1
    clock.t += 0.001
    assert w.check(clock()) is None and w.checks == 1  # not due yet
    clock.t += cfg.telemetry_stale_s + 0.01
    why = w.check(clock())
    assert why is not None and "telemetry stale: no ATTITUDE" in why and w.checks == 2
    w.attitude.seen(200, clock())
    w.position.seen(200, clock())
    clock.t += 0.01
    assert w.check(clock()) is None
    why = w.check(clock() - cfg.heartbeat_lost_s - 1.0, force=True)
    assert why is not None and "heartbeat lost" in why


def test_a_stale_attitude_read_late_is_not_answered_after_a_newer_one(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    _period(r, sc, T + 8, clock=clock)
    n = len(link.setpoints)
    r.on_position(PositionSample(T + 4, sc.initial_state.x_m, sc.initial_state.y_m, 0.0, 0.0), clock())
    r.on_attitude(AttitudeSample(T + 4, sc.initial_state.theta_rad, 0.0), clock(), 0)
    assert len(link.setpoints) == n  # its period is behind the last answer


def test_samples_the_link_skipped_count_for_the_stream_rate_but_are_never_fused(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    n_att, updates = r.att_stats.count, r.ekf.counters.attitude_updates + r.ekf.counters.gated_attitude
    for k in range(1, 5):
        r.on_telemetry_skipped(30, T + 4 * k, clock())  # ATTITUDE
        r.on_telemetry_skipped(32, T + 4 * k, clock())  # LOCAL_POSITION_NED
    assert r.att_stats.count == n_att + 4 and r.pos_stats.last_ms == T + 16
    assert r.ekf.counters.attitude_updates + r.ekf.counters.gated_attitude == updates and r.skipped_stale == 4
