"""The companion's loop driven in-process with synthetic telemetry (a recording stand-in for the link).

The session and flight tests run the real vehicle; these pin down the loop's own rules exactly:
one setpoint per ATTITUDE stamped with its time_boot_ms, neutral before mission start, mission time zero,
moving obstacles only from their stream, the moment-to-rate inversion, and the watchdogs.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from companion.config.companion import load_companion_config
from companion.config.controller import load_controller_config
from companion.config.scenario import load_scenario
from companion.control.controller import SequentialController, StepStatus
from companion.exit_codes import ExitCode
from companion.mavlink.link import LinkConfig, LinkCounters
from companion.mavlink.telemetry import AttitudeSample, PositionSample, VehicleHeartbeat
from companion.runtime.flight import FlightAbort, FlightRunner

ROOT = Path(__file__).resolve().parents[1]
HOLD = VehicleHeartbeat(0x81 | 0x80, (4 << 16) | (3 << 24), 3, False, 4, 3, 12, 2)
OFFBOARD = VehicleHeartbeat(0x81 | 0x80, 6 << 16, 4, True, 6, 0, 12, 2)


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class RecordingLink:
    def __init__(self):
        self.setpoints: list[tuple] = []
        self.texts: list[str] = []
        self.commands: list[tuple] = []
        self.timesyncs: list[int] = []
        self.counters = LinkCounters()
        self.config = LinkConfig("test", 1, 191, 1, 1)
        self.can_send = True

    def send_setpoint(self, t_ms, roll, pitch, yaw, thrust):
        self.setpoints.append((t_ms, roll, pitch, yaw, thrust))

    def statustext(self, sev, text):
        self.texts.append(text)

    def timesync_request(self, ts1_ns):
        self.timesyncs.append(ts1_ns)

    def command_long(self, cmd, *p):
        self.commands.append((cmd, p))

    def poll(self, timeout_s):
        return 0

    def close(self):
        pass


def _runner(tmp_path, scenario="c", controller_cls=SequentialController):
    sc = load_scenario(ROOT / "config" / "scenarios" / f"{scenario}.yaml")
    cfg = load_companion_config(ROOT / "config" / "companion.yaml")
    ccfg = load_controller_config(ROOT / "config" / "controller.yaml")
    ctrl = controller_cls(ccfg.model, ccfg, [o.barrier for o in sc.obstacles], True)
    clock = FakeClock()
    r = FlightRunner(sc, cfg, ctrl, ccfg.model, tmp_path, wall_clock=clock)
    link = RecordingLink()
    r.link = link
    r.session.link = link
    r.on_heartbeat(HOLD, clock())
    return r, link, sc, clock


def _period(r, sc, T, *, obstacle_xy=(10.0, 10.0), obstacle=True, state=None, clock=None):
    x0 = sc.initial_state
    st = state or (x0.x_m, x0.y_m, x0.theta_rad, 0.0, 0.0, 0.0)
    if clock is not None:
        clock.t += 0.004
    w = clock() if clock is not None else 0.0
    if obstacle and sc.moving_obstacles:
        r.on_obstacle(101, PositionSample(T, obstacle_xy[0], obstacle_xy[1], 0.0, 0.0), w)
    r.on_position(PositionSample(T, st[0], st[1], st[3], st[4]), w)
    r.on_attitude(AttitudeSample(T, st[2], st[5]), w, 0)


def _start(r, sc, clock, T0=1000, pre=100):
    for k in range(pre):
        _period(r, sc, T0 + 4 * k, clock=clock)
    r._offboard_commanded = True
    r.on_heartbeat(OFFBOARD, clock())
    return T0 + 4 * pre


def test_one_neutral_setpoint_per_attitude_before_mission_start(tmp_path):
    r, link, sc, clock = _runner(tmp_path)
    for k in range(10):
        _period(r, sc, 1000 + 4 * k, clock=clock)
    r.on_attitude(AttitudeSample(1036, sc.initial_state.theta_rad, 0.0), clock(), 0)  # a duplicate period
    r.on_attitude(AttitudeSample(1020, sc.initial_state.theta_rad, 0.0), clock(), 0)  # an old one
    assert [s[0] for s in link.setpoints] == [1000 + 4 * k for k in range(10)]
    hover = r.model.mass_kg * r.model.gravity_m_s2 / 40.0
    assert all(s[1:] == (0.0, 0.0, 0.0, pytest.approx(hover)) for s in link.setpoints)
    assert r.mission_t0_ms is None and r.steplog.rows == []


def test_mission_time_zero_is_the_first_attitude_after_an_offboard_heartbeat(tmp_path):
    r, link, sc, clock = _runner(tmp_path)
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    assert r.mission_t0_ms == T
    row = dict(zip(r.steplog.columns, r.steplog.rows[0]))
    assert row["t_s"] == 0.0 and row["time_boot_ms"] == T
    assert link.setpoints[-1][0] == T
    _period(r, sc, T + 4, clock=clock)
    row = dict(zip(r.steplog.columns, r.steplog.rows[1]))
    assert row["t_s"] == pytest.approx(0.004)


def test_setpoint_is_the_controller_output_through_the_rate_inverse_and_thrust_map(tmp_path):
    r, link, sc, clock = _runner(tmp_path)
    T = _start(r, sc, clock)
    for k in range(5):
        _period(r, sc, T + 4 * k, clock=clock)
    cols = r.steplog.columns
    for row, sp in zip(r.steplog.rows, link.setpoints[-5:]):
        d = dict(zip(cols, row))
        q = -d["est_theta_rate_rad_s"]
        expect = r.rate_inverse.pitch_rate_setpoint(q, d["moment_nm"])
        if abs(d["moment_nm"]) < 18.0:  # the loop does not clip: the plain formula
            assert expect == pytest.approx(q + d["moment_nm"] * r.rate_inverse.gain_rad_s_per_nm)
        assert sp[2] == pytest.approx(expect) and d["pitch_rate_sp_rad_s"] == pytest.approx(expect)
        assert sp[4] == pytest.approx(min(max(d["thrust_n"] / 40.0, 0.0), 1.0))
        assert sp[1] == 0.0 and sp[3] == 0.0
    # The EKF predicts with the input just sent, from that period's vehicle time on.
    t_last, F_last, M_last = r.ekf._inputs[-1]
    d = dict(zip(cols, r.steplog.rows[-1]))
    # on the estimators' clock: vehicle seconds from estimator_origin_ms (the held restart's, else 0)
    assert t_last == pytest.approx((d["time_boot_ms"] - r.estimator_origin_ms) / 1000.0)
    assert F_last == pytest.approx(d["thrust_n"])
    assert M_last == pytest.approx(max(-20.0, min(20.0, d["moment_nm"])), rel=1e-9)


def test_moving_obstacle_comes_only_from_its_stream_never_from_the_scenario_motion(tmp_path):
    r, link, sc, clock = _runner(tmp_path)
    T = _start(r, sc, clock)
    for k in range(3):
        _period(r, sc, T + 4 * k, obstacle_xy=(10.0, -7.0), clock=clock)
    d = dict(zip(r.steplog.columns, r.steplog.rows[-1]))
    # the scenario's analytic centre at t = 0 is (-2.5, 0); the stream says (10, -7)
    assert (d["obs_mover_x_m"], d["obs_mover_y_m"]) == (pytest.approx(10.0, abs=1e-6), pytest.approx(-7.0, abs=1e-6))


def test_stale_obstacle_track_aborts_and_stops_streaming(tmp_path):
    r, link, sc, clock = _runner(tmp_path)
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    k = 1
    while r.abort is None and k < 400:
        _period(r, sc, T + 4 * k, obstacle=False, clock=clock)
        k += 1
    assert r.abort is not None and r.abort[0] == ExitCode.WATCHDOG
    assert "obstacle track stale" in r.abort[1] and "sysid 101" in r.abort[1]
    assert 0.5 <= (k - 1) * 0.004 <= 0.52  # after stale_after_s of vehicle time, not before
    n = len(link.setpoints)
    _period(r, sc, T + 4 * (k + 1), clock=clock)
    assert len(link.setpoints) == n  # streaming stopped
    with pytest.raises(FlightAbort):
        r._pump(0.0)


class AlwaysInfeasible(SequentialController):
    def step(self, *a, **kw):
        res = super().step(*a, **kw)
        return res._replace(status=StepStatus.INFEASIBLE, fallback=True)


def test_repeated_infeasibility_aborts_after_the_configured_count(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a", AlwaysInfeasible)
    r.cfg = dataclasses.replace(r.cfg, watchdog=dataclasses.replace(r.cfg.watchdog, brake_before_hold_s=0.0))
    T = _start(r, sc, clock)
    limit = r.cfg.watchdog.max_consecutive_infeasible
    for k in range(limit - 1):
        _period(r, sc, T + 4 * k, clock=clock)
    assert r.abort is None
    _period(r, sc, T + 4 * limit, clock=clock)
    assert r.abort is not None and "infeasible" in r.abort[1] and f"{limit} steps in a row" in r.abort[1]


class InfeasibleRecording(SequentialController):
    """Feasible for the first ``feasible_steps`` steps, then infeasible ``infeasible_steps`` steps in a row (None:
    for ever), then feasible again; records each step's reference."""

    refs: list = []
    feasible_steps = 150
    infeasible_steps: int | None = 10

    def step(self, t, x, ref, obstacles):
        type(self).refs.append((ref.position_m, ref.velocity_m_s, ref.accel_m_s2, len(obstacles)))
        res = super().step(t, x, ref, obstacles)
        k = len(type(self).refs)
        if k <= self.feasible_steps or (self.infeasible_steps is not None
                                        and k > self.feasible_steps + self.infeasible_steps):
            return res
        return res._replace(status=StepStatus.INFEASIBLE, fallback=True)


class InfeasibleForEver(InfeasibleRecording):
    infeasible_steps = None


def _moving(k):
    """a_sitl's start (a level hover at (0, 3)), accelerating along x at 2 m/s^2 from mission start: 1.2 m/s
    when it gives up, never at rest."""
    t = 0.004 * k
    return (t * t, 3.0, 0.0, 2.0 * t, 0.0, 0.0)


def _give_up(r, sc, clock, T):
    InfeasibleRecording.refs = []
    n = InfeasibleRecording.feasible_steps + r.cfg.watchdog.max_consecutive_infeasible
    for k in range(n):
        _period(r, sc, T + 4 * k, clock=clock, state=_moving(k))
    assert r.abort is None and r._brake is not None and "infeasible" in r._brake.reason
    return n


def test_giving_up_brakes_with_the_barrier_on_for_at_most_the_bound_then_aborts(tmp_path):
    """Repeated infeasibility with a sound estimate: the loop keeps flying the controller (its barrier rows
    included), toward a stop where it gave up, for at most watchdog.brake_before_hold_s of mission time; the
    abort (and so the hold) follows, its reason saying so."""
    r, link, sc, clock = _runner(tmp_path, "a_sitl", InfeasibleRecording)
    bound = r.cfg.watchdog.brake_before_hold_s
    assert bound > 0.0  # the shipped configuration brakes first
    T = _start(r, sc, clock)
    k = n = _give_up(r, sc, clock, T)
    x_stop = (float(r.ekf.x[0]), float(r.ekf.x[1]))
    n_sent = len(link.setpoints)
    while r.abort is None and k < n + 2000:
        _period(r, sc, T + 4 * k, clock=clock, state=_moving(k))
        k += 1
    braked = k - n  # periods answered while braking (the abort is set in the last one's step)
    assert len(link.setpoints) == n_sent + braked
    assert braked == pytest.approx(bound / 0.004, abs=1.5)  # the bound, in mission time
    refs = InfeasibleRecording.refs[n:]
    assert len(refs) == braked
    # a stop from where it gave up, at the speed it had: the reference's velocity decays, never faster than
    # BRAKE_DECEL_M_S2, and its position moves on along the way it was going
    v0 = r._brake.ref.v0
    assert refs[0][0] == pytest.approx(x_stop, abs=0.01) and refs[0][1] == pytest.approx(v0, abs=0.03)  # a period on
    assert math.hypot(*v0) > 1.0
    speeds = [math.hypot(*v) for _, v, _, _ in refs]
    assert all(b < a for a, b in zip(speeds, speeds[1:]))
    assert max(math.hypot(*a) for _, _, a, _ in refs) <= 3.0 + 1e-9
    assert refs[-1][0][0] > refs[0][0][0]  # moving on in +x while it stops
    assert all(m == len(sc.obstacles) >= 1 for _, _, _, m in refs)  # the barrier's obstacles in every step
    code, reason = r.abort
    assert code == ExitCode.WATCHDOG and "infeasible" in reason and "braked" in reason and "time bound" in reason
    s = r._summary(code, reason)["brake"]
    assert s["start_t_s"] == pytest.approx(0.004 * (n - 1)) and s["stopped"] is False
    assert s["end_t_s"] - s["start_t_s"] == pytest.approx(bound, abs=0.0041) and s["start_speed_m_s"] > 1.0


def test_braking_ends_once_the_estimate_is_at_rest_and_level(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a_sitl", InfeasibleRecording)
    T = _start(r, sc, clock)
    k = n = _give_up(r, sc, clock, T)
    x, _, _, v, _, _ = _moving(n)
    while r.abort is None and k < n + 1000:  # decelerating at 4 m/s^2 to a stop, level
        v = max(0.0, v - 4.0 * 0.004)
        x += v * 0.004
        _period(r, sc, T + 4 * k, clock=clock, state=(x, 3.0, 0.0, v, 0.0, 0.0))
        k += 1
    assert r.abort is not None and "at rest and level" in r.abort[1] and r._brake.stopped
    assert r._brake.end_s - r._brake.start_s < r.cfg.watchdog.brake_before_hold_s


def test_an_infeasible_step_while_braking_ends_the_brake_at_once(tmp_path):
    # the fallback's input is no brake (on PX4 SIH it flipped a braking vehicle, docs/sitl-px4.md): hand over
    r, link, sc, clock = _runner(tmp_path, "a_sitl", InfeasibleForEver)
    T = _start(r, sc, clock)
    n = _give_up(r, sc, clock, T)
    _period(r, sc, T + 4 * n, clock=clock, state=_moving(n))
    assert r.abort is not None and "infeasible again" in r.abort[1] and r._brake.end_s == pytest.approx(
        0.004 * n)


def test_an_unsound_estimate_while_braking_aborts_at_once(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a_sitl", InfeasibleRecording)
    T = _start(r, sc, clock)
    n = _give_up(r, sc, clock, T)
    sent = len(link.setpoints)
    r.ekf.kf.x[0] = float("nan")
    _period(r, sc, T + 4 * n, clock=clock, state=_moving(n))
    assert r.abort is not None and "estimator diverged" in r.abort[1] and len(link.setpoints) == sent


def test_estimator_divergence_aborts_before_computing_from_the_estimate(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    assert r.abort is None
    n = len(link.setpoints)
    r.ekf.kf.x[0] = float("nan")
    _period(r, sc, T + 4, clock=clock)
    assert r.abort is not None and "estimator diverged" in r.abort[1] and "not finite" in r.abort[1]
    assert len(link.setpoints) == n  # nothing was sent from the broken estimate


def test_a_covariance_beyond_the_bound_aborts(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    r.ekf.kf.P[:2, :2] *= 1e6  # position 1-sigma ~ 10 m: no single update can hide that...
    r.ekf.predict_to((T + 4 - r.estimator_origin_ms) / 1000.0)
    ok, why = r.ekf.healthy(r.cfg.watchdog.max_position_sigma_m, r.cfg.watchdog.max_angle_sigma_rad)
    assert not ok and "position 1-sigma" in why
    r.on_attitude(AttitudeSample(T + 4, sc.initial_state.theta_rad, 0.0), clock(), 0)  # ...without a position update
    assert r.abort is not None and "position 1-sigma" in r.abort[1]


def test_consecutive_gated_measurements_abort(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    x0 = sc.initial_state
    far = (x0.x_m + 5.0, x0.y_m, x0.theta_rad + 1.0, 0.0, 0.0, 0.0)  # 5 m and 1 rad away: outliers
    k = 1
    while r.abort is None and k < 200:
        _period(r, sc, T + 4 * k, state=far, clock=clock)
        k += 1
    assert r.abort is not None and "measurements in a row" in r.abort[1]
    assert r.ekf.counters.gated_position >= 1 and r.ekf.counters.gated_attitude >= 1


def test_stale_telemetry_on_the_wall_clock_aborts(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    r._streams_established = True
    r._pump(0.0)  # fresh: nothing happens
    clock.t += r.cfg.watchdog.telemetry_stale_s + 0.01
    with pytest.raises(FlightAbort, match="telemetry stale: no ATTITUDE"):
        r._pump(0.0)


def test_vehicle_leaving_offboard_in_flight_aborts(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    r.on_heartbeat(dataclasses.replace(HOLD, armed=True), clock())
    assert r.abort is not None and "left OFFBOARD" in r.abort[1] and "AUTO.LOITER" in r.abort[1]


def _start_on_ack(r, sc, clock, T0=1000, pre=100):
    """As _start, but the OFFBOARD switch is seen only in its COMMAND_ACK (no HEARTBEAT has shown it yet)."""
    for k in range(pre):
        _period(r, sc, T0 + 4 * k, clock=clock)
    r._offboard_commanded = True
    r.on_command_ack(176, 0)  # MAV_CMD_DO_SET_MODE, MAV_RESULT_ACCEPTED
    return T0 + 4 * pre


def test_one_heartbeat_from_before_the_acknowledged_switch_does_not_abort_the_next_one_does(tmp_path):
    # PX4 SIH (session 6, final-a-ev run02): ACK ACCEPTED, the mission started on it, and 13 ms later a HEARTBEAT
    # composed before the switch still said AUTO.LOITER; the companion aborted a flight PX4 was flying in OFFBOARD
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start_on_ack(r, sc, clock)
    _period(r, sc, T, clock=clock)
    assert r.mission_t0_ms == T
    r.on_heartbeat(dataclasses.replace(HOLD, armed=True), clock())
    assert r.abort is None  # taken as sent before the switch
    _period(r, sc, T + 4, clock=clock)
    r.on_heartbeat(dataclasses.replace(HOLD, armed=True), clock())  # the vehicle really is in LOITER
    assert r.abort is not None and "left OFFBOARD" in r.abort[1] and "AUTO.LOITER" in r.abort[1]


def test_once_a_heartbeat_showed_offboard_the_first_other_mode_aborts(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start_on_ack(r, sc, clock)
    _period(r, sc, T, clock=clock)
    r.on_heartbeat(OFFBOARD, clock())
    r.on_heartbeat(dataclasses.replace(HOLD, armed=True), clock())
    assert r.abort is not None and "left OFFBOARD" in r.abort[1]


def test_summary_keys_of_the_controller_issue_are_present(tmp_path):
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    for k in range(20):
        _period(r, sc, T + 4 * k, clock=clock)
    s = r._summary(ExitCode.OK, "test")
    for key in ("scenario", "cbf", "steps", "min_clearance_m", "collided", "infeasible_steps", "fallback_steps",
                "max_cbf_residual", "final_error_m", "settle_time_s", "min_thrust_n", "max_thrust_n",
                "max_abs_moment_nm", "step_time_us_median", "step_time_us_p99"):
        assert key in s
    assert s["clearance_source"] == "estimate" and s["steps"] == 20
    x0 = sc.initial_state
    expect = math.hypot(x0.x_m - 3.0, x0.y_m - 3.0) - 1.5
    assert s["min_clearance_m"] == pytest.approx(expect, abs=1e-3)


class _RecordingController(SequentialController):
    calls: list = []

    def step(self, t, x, ref, obstacles):
        type(self).calls.append((t, tuple(float(v) for v in x), ref))
        return super().step(t, x, ref, obstacles)


def test_a_measured_round_trip_moves_the_step_to_the_state_and_time_its_setpoint_meets(tmp_path):
    """TIMESYNC answers say the round trip is 40 ms (vehicle time): each step then acts on the state predicted
    10 periods ahead with the inputs in flight, at mission time t + 40 ms, and its input is scheduled in the EKF
    from T + 40 ms on. Without answers (and in lockstep, where tc1 = ts1) nothing changes."""
    _RecordingController.calls = []
    r, link, sc, clock = _runner(tmp_path, scenario="a", controller_cls=_RecordingController)
    T = _start(r, sc, clock)
    assert link.timesyncs, "TIMESYNC requests go out beside the setpoints"
    for ts1 in list(link.timesyncs):
        r.on_timesync(ts1 + 40_000_000, ts1)
    r.on_timesync(123 + 40_000_000, 123)  # an answer to nothing we sent: ignored
    assert r.rtt.samples == len(link.timesyncs) and r.rtt.periods == 10
    _period(r, sc, T, clock=clock)
    t_c, x_c, _ = _RecordingController.calls[-1]
    d = dict(zip(r.steplog.columns, r.steplog.rows[-1]))
    assert d["t_s"] == 0.0 and t_c == pytest.approx(0.04) and d["compensated_delay_s"] == pytest.approx(0.04)
    # held on its side at rest with nothing scheduled yet: the default (hover thrust, no moment) for 40 ms, so
    # sideways thrust 9.81 N toward -x and gravity: both x and y fall by g D^2 / 2
    fall = 0.5 * 9.81 * 0.04**2
    assert x_c[0] == pytest.approx(d["est_x_m"] - fall, abs=1e-9)
    assert x_c[1] == pytest.approx(d["est_y_m"] - fall, abs=1e-9)
    assert r.inputs._items[-1][0] == pytest.approx((T - r.estimator_origin_ms) / 1000 + 0.04)
    # lockstep: the vehicle's clock waits for us, tc1 == ts1; once the window holds those, no compensation
    answered, k = len(link.timesyncs), 1
    while r.rtt.samples < answered + 9:
        _period(r, sc, T + 4 * k, clock=clock)
        k += 1
        for ts1 in link.timesyncs[answered + (r.rtt.samples - answered):]:
            r.on_timesync(ts1, ts1)
    assert r.rtt.periods == 0
    _period(r, sc, T + 4 * k, clock=clock)
    assert dict(zip(r.steplog.columns, r.steplog.rows[-1]))["compensated_delay_s"] == 0.0
    assert _RecordingController.calls[-1][0] == pytest.approx(k * 0.004)


def test_in_one_poll_only_the_newest_attitude_is_answered_and_mission_zero_keeps_its_order(tmp_path):
    """A loop that fell behind reads several periods in one poll: it answers only the newest (counting the
    skipped ones). An ATTITUDE read before the OFFBOARD HEARTBEAT in the same poll is not mission time zero."""
    r, link, sc, clock = _runner(tmp_path)
    T = 1000
    for k in range(5):
        _period(r, sc, T + 4 * k, clock=clock)
    n = len(link.setpoints)
    r._in_poll = True  # what _pump does around link.poll
    for k in range(5, 9):
        _period(r, sc, T + 4 * k, clock=clock)
    r._in_poll = False
    r._flush_answer()
    assert [s[0] for s in link.setpoints[n:]] == [T + 4 * 8] and r.skipped_stale == 3
    # the OFFBOARD HEARTBEAT arrives after the ATTITUDE of period T9 in the same poll
    r._offboard_commanded = True
    r._in_poll = True
    _period(r, sc, T + 4 * 9, clock=clock)
    r.on_heartbeat(OFFBOARD, clock())
    r._in_poll = False
    r._flush_answer()
    assert r.mission_t0_ms is None and link.setpoints[-1][0] == T + 36
    _period(r, sc, T + 4 * 10, clock=clock)
    assert r.mission_t0_ms == T + 40


def _gated_kind_flight(tmp_path, pos_off_m, att_off_rad, periods=200):
    """Position and ATTITUDE offset from the true (hovering) state by their own amounts; returns (runner,
    periods flown until the abort, or None)."""
    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    _period(r, sc, T, clock=clock)
    x0 = sc.initial_state
    for k in range(1, periods):
        clock.t += 0.004
        w = clock()
        r.on_position(PositionSample(T + 4 * k, x0.x_m + pos_off_m, x0.y_m, 0.0, 0.0), w)
        r.on_attitude(AttitudeSample(T + 4 * k, x0.theta_rad + att_off_rad, 0.0), w, 0)
        if r.abort is not None:
            return r, k
    return r, None


def test_gated_attitude_is_not_hidden_by_accepted_positions(tmp_path):
    """Every ATTITUDE gated while every position is accepted: the attitude's own run reaches the watchdog's
    limit (a counter shared by both kinds was reset by each accepted position and never got past 1)."""
    r, k = _gated_kind_flight(tmp_path, 0.0, 1.0)
    limit = r.cfg.watchdog.max_consecutive_gated
    assert r.abort is not None and f"rejected {limit} attitude measurements in a row" in r.abort[1], r.abort
    assert k == limit
    c = r.ekf.counters
    assert c.consecutive_gated_attitude == limit and c.consecutive_gated_position == 0
    assert c.gated_position == 0 and c.gated_attitude == limit


def test_gated_runs_of_the_two_kinds_do_not_add_up(tmp_path):
    """Both kinds gated every period: each kind's run counts its own samples, so the watchdog fires after
    max_consecutive_gated periods, not after half as many (a shared counter counted both kinds in one run)."""
    r, k = _gated_kind_flight(tmp_path, 5.0, 1.0)
    limit = r.cfg.watchdog.max_consecutive_gated
    assert r.abort is not None and f"rejected {limit} position measurements in a row" in r.abort[1], r.abort
    assert k == limit
    c = r.ekf.counters
    assert c.consecutive_gated_position == limit and c.consecutive_gated_attitude == limit
