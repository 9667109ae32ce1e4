"""The per-period loop: what arrived → the estimate → the newest ATTITUDE answered.

Each period the vehicle sends its telemetry stamped with one time_boot_ms T (obstacle LOCAL_POSITION_NED,
vehicle LOCAL_POSITION_NED, ATTITUDE). :meth:`PeriodLoop._pump` reads the link within its budget
(companion/mavlink/link.py: a bounded count of datagrams and a bounded time), then :meth:`_flush_answer`
does the period's work once, for what that poll brought:

- obstacle samples go to their trackers as they arrive (cheap, time-ordered by the tracker);
- of the vehicle's samples only the newest are fused: the newest position not after the newest ATTITUDE,
  that ATTITUDE, then (after the answer) a position newer than it. Older ones are counted
  (``skipped_samples``), never replayed. When the gap to the estimator's time exceeds
  :data:`CATCH_UP_AFTER_PERIODS`, the estimator first catches up with one prediction over the gap
  (:meth:`PlanarEKF.catch_up_to`), so a loop that fell behind does bounded work, not work that grows with
  the backlog;
- the newest ATTITUDE is answered with one SET_ATTITUDE_TARGET stamped with its T; older ones read in the
  same poll are not answered (``skipped_stale``). In lockstep, and whenever the loop keeps up, every poll
  brings one period and every ATTITUDE is answered.

Outside a poll (tests drive the handlers directly) each sample is handled at once.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from companion.control.barrier import ObstacleState
from companion.control.controller import StartupError, StepStatus
from companion.control.reference import StopRef
from companion.control.outofplane import tilt_compensation
from companion.estimation.ekf import UpdateResult
from companion.estimation.tracker import StaleTrackError
from companion.exit_codes import ExitCode
from companion.mavlink.link import MSG_ID_ATTITUDE, MSG_ID_LOCAL_POSITION_NED, now_ns
from companion.mavlink.telemetry import AttitudeSample, PositionSample
from companion.model.params import thrust_limited_moment_nm

log = logging.getLogger(__name__)

CATCH_UP_AFTER_PERIODS = 2.5  # a gap longer than this is predicted over in one step (catch_up_to)
# Reacquisition (_maybe_reacquire): the estimate is re-initialised from the newest position + ATTITUDE pair
# when the gate refuses an update right after a lapse of the loop: a catch-up over a gap, or the mission start
# (the estimate was held while the vehicle may already have flown). A loop that missed part of the flight
# (starved of CPU while the vehicle flew on the setpoint it had; issue 13: 184 ms before mission start, the
# vehicle 0.17 m and 1.8 m/s from the held estimate) predicts over the gap with inputs the vehicle did not fly,
# the gate then refuses every sample (its innovation grows faster than the covariance) and the divergence
# watchdog aborts. Every state is measured (the autopilot's own estimate, which its hold would fly on too),
# so the measurement is then the better estimate, but only if the vehicle could have flown there in the gap:
# a position (velocity) further from the estimate than a_max gap^2 (2 a_max gap), a_max the thrust map's
# full thrust over the mass plus g, plus REACQUIRE_MARGIN_M (_M_S), is a fault, not a lapse: it is left to the
# gate and its watchdog (max_consecutive_gated), as is any disagreement in steady flight.
REACQUIRE_MARGIN_M = 0.1
REACQUIRE_MARGIN_M_S = 0.2
# Catching up on a backlog (_drain_if_behind): when a poll stopped at its reading budget with more waiting and
# the newest ATTITUDE read is old, the loop reads on (Link.catch_up), without answering the stale periods in
# between, for at most DRAIN_CAP_S, then answers the newest it found. "Old": DRAIN_WHEN_BEHIND_S (wall) since
# an ATTITUDE was read, or an age of the newest ATTITUDE (vehicle time against the wall,
# companion/runtime/watchdogs.py) of DRAIN_WHEN_BEHIND_PERIODS control periods: a loop starved of CPU under a junk flood (issue 13) woke to a socket of junk, read one
# budget of it, found no ATTITUDE in it and judged the telemetry stale while fresh telemetry waited behind
# the junk; a loop that fell behind its TCP stream (docs/sitl-ardupilot.md S6.5) read an ATTITUDE every poll,
# each one period newer than the last but further behind the vehicle, and never caught up. On TCP the catch-up
# reads everything waiting at once and skips the stale telemetry undecoded from its frame headers, so reading
# through a second of backlog costs milliseconds. A poll that leaves nothing waiting tells the watchdogs that
# the newest sample is fresh (Watchdogs.caught_up).
DRAIN_WHEN_BEHIND_S = 0.1
DRAIN_WHEN_BEHIND_PERIODS = 2.0
DRAIN_CAP_S = 0.05
# A held estimate restarts at the first ATTITUDE after a TIMESYNC reply that shows the vehicle handled our
# request in the period we sent it beside (a round trip of 0): the vehicle has our stream, and the bundled one
# draws its pre-mission noise from then on as a function of its seed and vehicle time alone, however long the
# wall-clock start-up before took (a lockstep run then repeats exactly). Without such a reply the start-up
# streams this much longer before OFFBOARD and flies without the restart.
HELD_RESTART_FALLBACK_MS = 2000
# Before the mission a pump waits this long (wall) at most for an ATTITUDE (see _pump).
PRE_MISSION_PUMP_CAP_S = 0.25
# giving up (PeriodLoop._give_up): braking ends when the estimate is this still, or at its time bound
BRAKE_STOP_SPEED_M_S = 0.2
BRAKE_LEVEL_RAD = 0.1
BRAKE_LEVEL_RATE_RAD_S = 0.5
BRAKE_DECEL_M_S2 = 3.0  # the stop's reference decelerates at most this hard (StopRef)


@dataclasses.dataclass
class BrakeState:
    start_s: float  # mission time braking began
    until_s: float  # its bound
    code: ExitCode  # the abort that follows
    reason: str
    ref: "StopRef"
    start_speed_m_s: float
    end_s: float | None = None
    end_speed_m_s: float | None = None
    stopped: bool = False
PRE_MISSION_PUMP_MAX_POLLS = 50


class StopRequested(Exception):
    """SIGINT / SIGTERM: end the session safely and exit 0."""


class FlightAbort(Exception):
    def __init__(self, code: ExitCode, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class PeriodLoop:
    """Mixin of :class:`companion.runtime.flight.FlightRunner`: the per-period work (its state is set up
    in the runner's constructor)."""

    # ------------------------------------------------------------------------------------ pump
    def _pump(self, timeout_s: float) -> None:
        """One poll of the link within its budget, the period's work for what it brought, the watchdogs.

        Before the mission a pump returns only after an ATTITUDE was read (or after PRE_MISSION_PUMP_CAP_S),
        and the link holds back what came after the newest one (Link.hold_after_last_attitude): the start-up's
        decisions (arm, OFFBOARD, ...) are taken right after a period was answered, knowing exactly what the
        vehicle sent before it. In lockstep they then fall on the same vehicle periods in every run, whatever
        the scheduling (issue 19)."""
        self._attitudes_this_poll = 0
        self._in_poll = True
        try:
            self.link.poll(timeout_s)
            self._drain_if_behind()
            if self.mission_t0_ms is None and not self._ending:
                # rt's bounds kept, small's guarantee kept: more bounded polls (each within the link's read budget)
                # until an ATTITUDE is in, at most PRE_MISSION_PUMP_MAX_POLLS / PRE_MISSION_PUMP_CAP_S (wall), the
                # watchdogs still checked on their own timer between them
                t_end = self.clock() + PRE_MISSION_PUMP_CAP_S
                polls = 1
                while self._attitudes_this_poll == 0 and polls < PRE_MISSION_PUMP_MAX_POLLS \
                        and self.clock() < t_end and self.abort is None:
                    why = self.watchdogs.check(self.session.vehicle.heartbeat_wall_s)
                    if why is not None:
                        self._set_abort(ExitCode.WATCHDOG, why)
                        break
                    self.link.poll(timeout_s)
                    polls += 1
        finally:
            self._in_poll = False
        self._flush_answer()
        if self._ending:
            return
        if self.abort is None:
            why = self.watchdogs.check(self.session.vehicle.heartbeat_wall_s)
            if why is not None:
                self._set_abort(ExitCode.WATCHDOG, why)
        if self.abort is not None:
            raise FlightAbort(*self.abort)
        if self.stop_requested():
            raise StopRequested()

    def _drain_if_behind(self) -> None:
        """Inside a poll: read on (DRAIN_WHEN_BEHIND_*, DRAIN_CAP_S) while the link has a backlog and the newest
        ATTITUDE read is old (by its age, or by the wall time since one was read); the poll then answers the
        newest period read. Bounded in wall time (Link.catch_up, or the link's bounded polls), so a flood the
        loop cannot outread still leaves the watchdogs their turn after DRAIN_CAP_S. A poll that leaves the link
        empty re-anchors the watchdogs' telemetry age (Watchdogs.caught_up)."""
        st = self.watchdogs.attitude
        seen = st.last_wall_s
        backlog = getattr(self.link, "backlog", None)
        if backlog is None:
            return  # a link that does not say (test doubles): no catch-up, no re-anchoring
        if backlog and seen is not None:
            now = self.clock()
            age = st.age_s(now)
            if now - seen >= DRAIN_WHEN_BEHIND_S or (age is not None
                                                     and age >= DRAIN_WHEN_BEHIND_PERIODS * self.cfg.period_s):
                self.backlog_drains += 1
                catch_up = getattr(self.link, "catch_up", None)
                if catch_up is not None:
                    catch_up(DRAIN_CAP_S)
                else:
                    t_end = now + DRAIN_CAP_S
                    while self.link.backlog and self.clock() < t_end:
                        self.link.poll(0.0)
        if not self.link.backlog:
            self.watchdogs.caught_up()

    def _set_abort(self, code: ExitCode, reason: str) -> None:
        if self.abort is None:
            self.abort = (code, reason)
            self.streaming = False  # stop at once: our setpoints are no longer trusted

    # ------------------------------------------------------------------------------------ arrivals
    def on_position(self, sample: PositionSample, wall_s: float) -> None:
        self.watchdogs.position.seen(sample.time_boot_ms, wall_s)
        self._note_time(sample.time_boot_ms)
        if self._in_poll:
            self._poll_positions.append(sample)
        else:
            self._fuse_position(sample)

    def on_attitude(self, sample: AttitudeSample, wall_s: float, arrival_ns: int) -> None:
        self._attitudes_this_poll += 1
        self.watchdogs.attitude.seen(sample.time_boot_ms, wall_s)
        self._note_time(sample.time_boot_ms)
        # with whether OFFBOARD had been seen when it arrived: mission time zero is the first ATTITUDE received
        # after that HEARTBEAT, not one read before it in the same poll
        pending = (sample, arrival_ns, self._offboard_seen)
        if self._in_poll:
            if self._pending_answer is not None:
                self.skipped_stale += 1  # a newer period is here: the older one is not answered
                self.skipped_samples += 1
            self._pending_answer = pending
        else:
            self._pending_answer = pending
            self._flush_answer()

    def on_telemetry_skipped(self, msg_id: int, t_ms: int, wall_s: float) -> None:
        """A sample the link read but did not decode (a newer one of its kind was in the same poll): it counts
        for the stream's rate and staleness, and as skipped; it is never fused."""
        if msg_id == MSG_ID_ATTITUDE:
            self.watchdogs.attitude.seen(t_ms, wall_s)
            self.skipped_stale += 1
        elif msg_id == MSG_ID_LOCAL_POSITION_NED:
            self.watchdogs.position.seen(t_ms, wall_s)
        self.skipped_samples += 1

    def _vt(self, t_ms: int) -> float:
        """The estimators' time (s) of a vehicle time_boot_ms (from estimator_origin_ms)."""
        return (t_ms - self.estimator_origin_ms) / 1000.0

    def _note_time(self, t_ms: int) -> None:
        if self.latest_ms is None or t_ms > self.latest_ms:
            self.latest_ms = t_ms

    def _flush_answer(self) -> None:
        """The period's work for what one poll brought (see the module's docstring)."""
        pending, self._pending_answer = self._pending_answer, None
        positions, self._poll_positions = self._poll_positions, []
        if self.ekf is None:
            return  # the estimator is built when the vehicle is heard: nothing is answered before
        self._handler_ns = now_ns()
        self._caught_up = False
        if pending is None:
            if positions:
                self.skipped_samples += len(positions) - 1
                self._fuse_position(positions[-1])
            return
        t_ms = pending[0].time_boot_ms
        before = [p for p in positions if p.time_boot_ms <= t_ms]
        after = [p for p in positions if p.time_boot_ms > t_ms]
        if before:
            self.skipped_samples += len(before) - 1
            self._fuse_position(before[-1])
        ekf_ns = self._fuse_attitude(pending[0])
        self._maybe_reacquire()
        self._caught_up = False
        if self.streaming and self.abort is None and self.link.can_send:
            self._answer(pending[0], pending[1], ekf_ns, pending[2])
        if after:
            self.skipped_samples += len(after) - 1
            self._fuse_position(after[-1])

    # ------------------------------------------------------------------------------------ estimate
    def _catch_up(self, t_s: float) -> None:
        ekf = self.ekf
        if ekf.initialised and t_s - ekf.t_s > CATCH_UP_AFTER_PERIODS * self.cfg.period_s:
            ekf.catch_up_to(t_s)
            self.catch_ups += 1
            self._caught_up = True

    def _count_gated(self, stream: int, res: UpdateResult, t_ms: int) -> None:
        if res is UpdateResult.GATED:
            self._gated_runs[stream] += 1
        elif res is UpdateResult.ACCEPTED:
            self._gated_runs[stream] = 0
            self._last_accepted_ms[stream] = t_ms

    def _maybe_reacquire(self, at_start: bool = False) -> None:
        """Re-initialise the estimate from the newest position and ATTITUDE when the gate refused the newest
        update right after a catch-up or at mission start (``at_start``), and the measurement is one the vehicle
        could have reached in the gap since the last accepted update (see REACQUIRE_MARGIN_M). Never while the
        estimate is held (before the mission), never from a position more than two periods from the ATTITUDE."""
        att, pos, ekf = self._last_att, self._last_pos, self.ekf
        if att is None or pos is None or not ekf.initialised or ekf.held or max(self._gated_runs) == 0:
            return
        # the gap: since the last update the gate accepted of a stream it now refuses
        since = [t for t, n in zip(self._last_accepted_ms, self._gated_runs) if n > 0]
        if not (at_start or self._caught_up) or None in since:
            return
        dt_s = (att.time_boot_ms - pos.time_boot_ms) / 1000.0
        gap_s = (att.time_boot_ms - min(since)) / 1000.0
        if abs(dt_s) > 2.0 * self.cfg.period_s or gap_s <= 0.0:
            return
        x = ekf.x
        a_max = self.actuator.thrust.force_n(1.0) / self.model.mass_kg + self.model.gravity_m_s2
        dp = math.hypot(pos.x_m - x[0], pos.y_m - x[1])
        dv = math.hypot(pos.vx_m_s - x[3], pos.vy_m_s - x[4])
        if dp > a_max * gap_s**2 + REACQUIRE_MARGIN_M or dv > 2.0 * a_max * gap_s + REACQUIRE_MARGIN_M_S:
            self.reacquire_refused += 1
            if self.reacquire_refused <= 5:
                log.warning("not reacquired at time_boot_ms %d: %.2f m / %.2f m/s from the estimate after a %.3f s "
                            "gap is more than the vehicle can fly (a_max %.1f m/s^2)", att.time_boot_ms, dp, dv,
                            gap_s, a_max)
            return
        why = "at mission start" if at_start else "after a catch-up"
        ekf.reacquire(self._vt(att.time_boot_ms), [pos.x_m + pos.vx_m_s * dt_s, pos.y_m + pos.vy_m_s * dt_s,
                                                   att.theta_rad, pos.vx_m_s, pos.vy_m_s, att.theta_rate_rad_s])
        self._gated_runs = [0, 0]
        self._last_accepted_ms = [att.time_boot_ms, att.time_boot_ms]
        n = ekf.counters.reacquisitions
        if n <= 5 or n % 100 == 0:
            log.warning("estimate reacquired from the measurements at time_boot_ms %d (%s over %.3f s; %d so far)",
                        att.time_boot_ms, why, gap_s, n)

    def _fuse_position(self, sample: PositionSample) -> None:
        self._last_pos = sample
        if not self.ekf.initialised:
            self._pending_pos = sample
            return
        t0 = time.perf_counter_ns()
        t_s = self._vt(sample.time_boot_ms)
        self._catch_up(t_s)
        self._count_gated(0, self.ekf.update_position(t_s, sample.x_m, sample.y_m, sample.vx_m_s, sample.vy_m_s),
                          sample.time_boot_ms)
        self._ekf_ns = time.perf_counter_ns() - t0

    def _fuse_attitude(self, sample: AttitudeSample) -> int:
        """The attitude update; returns the estimator's time this period (position + attitude, ns)."""
        t_s = self._vt(sample.time_boot_ms)
        ekf_ns = 0
        if not self.ekf.initialised:
            p = self._pending_pos
            if p is not None:
                self.ekf.initialise(
                    t_s, [p.x_m, p.y_m, sample.theta_rad, p.vx_m_s, p.vy_m_s, sample.theta_rate_rad_s]
                )
                self._pending_pos = None
        elif self.took_over and self.mission_t0_ms is None and self._last_pos is not None \
                and self._last_pos.time_boot_ms == sample.time_boot_ms:
            # taken over, before our mission: the vehicle's own hold/land controller flies it with inputs we
            # do not know, so the estimate follows the measurements (re-initialised each period)
            p = self._last_pos
            self.ekf.initialise(t_s, [p.x_m, p.y_m, sample.theta_rad, p.vx_m_s, p.vy_m_s, sample.theta_rate_rad_s])
        elif self.held_restart_ms is None and self.ekf.held and self._in_step_reply and not self._restart_closed \
                and self._last_pos is not None and self._last_pos.time_boot_ms == sample.time_boot_ms:
            # the held restart (HELD_RESTART_FALLBACK_MS): the estimators' clock starts at this period
            self.held_restart_ms = self.estimator_origin_ms = sample.time_boot_ms
            t_s = 0.0
            p = self._last_pos
            self.ekf.initialise(t_s, [p.x_m, p.y_m, sample.theta_rad, p.vx_m_s, p.vy_m_s, sample.theta_rate_rad_s])
            for tr in self.trackers.values():
                tr.restart()  # on the new clock from its next sample
            if self.rtt is not None:
                self.rtt.clear()  # a round trip measured before the vehicle had our stream is not the loop's
            log.info("held estimate restarted at time_boot_ms %d (first setpoint %s)", sample.time_boot_ms,
                     self.first_setpoint_ms)
        else:
            t0 = time.perf_counter_ns()
            self._catch_up(t_s)
            self._count_gated(1, self.ekf.update_attitude(t_s, sample.theta_rad, sample.theta_rate_rad_s),
                              sample.time_boot_ms)
            self._last_att = sample
            ekf_ns = time.perf_counter_ns() - t0 + self._ekf_ns
            self._ekf_ns = 0
        return ekf_ns

    # ------------------------------------------------------------------------------------ answer
    def _answer(self, sample: AttitudeSample, arrival_ns: int, ekf_ns: int, offboard_seen: bool | None = None) -> None:
        """One setpoint for this ATTITUDE. ``offboard_seen``: whether OFFBOARD had been seen when it arrived
        (None: now)."""
        t_ms = sample.time_boot_ms
        seen = self._offboard_seen if offboard_seen is None else offboard_seen
        if self._last_answered_ms is not None and t_ms <= self._last_answered_ms:
            return  # a duplicate, or an old ATTITUDE arriving late: its period has been answered
        interval_ms = None if self._last_answered_ms is None else t_ms - self._last_answered_ms
        self._last_answered_ms = t_ms
        # The TIMESYNC goes out before this period's setpoint: a vehicle that applies a setpoint over the period
        # it answers (the bundled one, also in lockstep) then reports tc1 = T when there is no delay.
        self._maybe_timesync(t_ms)
        if self.mission_t0_ms is None and seen:
            self._start_mission(t_ms)
            if self.abort is not None:
                return
        if self.mission_t0_ms is None and self._offboard_commanded and self.ekf.initialised and not self._ending:
            # OFFBOARD requested, not yet seen: the vehicle may already be flying our setpoints (its HEARTBEAT and
            # ACK can be lost together), so fly the controller at mission time 0, never the neutral setpoint.
            self._control_step(t_ms, sample, arrival_ns, ekf_ns, interval_ms, t_override_s=0.0)
            return
        if self.mission_t0_ms is None or not self.ekf.initialised:
            self._sent(t_ms, *self._neutral_setpoint(t_ms))
            return
        self._control_step(t_ms, sample, arrival_ns, ekf_ns, interval_ms)

    def _neutral_setpoint(self, t_ms: int) -> tuple[float, float, float, float]:
        """Hover thrust, zero rates: what is streamed before the mission."""
        return 0.0, 0.0, 0.0, self.actuator.neutral_thrust(self.model.hover_thrust_n)

    def _sent(self, t_ms: int, p: float, q: float, r: float, thrust: float) -> None:
        self.link.send_setpoint(t_ms, p, q, r, thrust)
        self.setpoints_sent += 1
        now = self.clock()
        if self._last_setpoint_wall_s is not None and self.mission_t0_ms is not None:
            gap_ms = 1000.0 * (now - self._last_setpoint_wall_s)
            if gap_ms > self.max_setpoint_gap_ms:
                self.max_setpoint_gap_ms = gap_ms
                self.max_setpoint_gap_at_ms = t_ms  # the period whose setpoint ended the longest gap
        self._last_setpoint_wall_s = now
        if self.first_setpoint_ms is None:
            self.first_setpoint_ms = t_ms

    def _obstacle_states(self, t_mission_s: float, t_vehicle_s: float) -> list[ObstacleState]:
        """Static obstacles from the scenario; moving ones ONLY from their tracked MAVLink stream, with the
        scenario's radius for that sysid (never the scenario's analytic motion)."""
        out = []
        for o, static in zip(self.scenario.obstacles, self._static_states):
            if static is not None:
                out.append(static)
            else:
                e = self.trackers[int(o.mavlink_sysid)].estimate(t_vehicle_s)  # type: ignore[arg-type]
                out.append(ObstacleState(o.id, e.center_m, e.velocity_m_s, e.accel_m_s2, float(o.radius_m)))
        if self.margin.cfg.sigma_factor > 0.0:  # px4: widened by the autopilot's accuracy, at its rate
            mg, mg_rate = self.margin.at(t_vehicle_s)
            out = [dataclasses.replace(ob, radius_m=ob.radius_m + mg, radius_rate_m_s=ob.radius_rate_m_s + mg_rate)
                   for ob in out]
        return out

    def _start_mission(self, t_ms: int) -> None:
        self.mission_t0_ms = t_ms
        self.link.hold_after_last_attitude = False
        self.ekf.set_held(False)
        self._maybe_reacquire(at_start=True)  # a held estimate the vehicle flew away from (a starved loop)
        self.ctrl.reset()
        if self.margin.cfg.sigma_factor > 0.0:  # the barriers begin now, widened by the accuracy reported so far
            self.margin.start(self._vt(t_ms))
        try:
            obstacles = self._obstacle_states(0.0, self._vt(t_ms))
            self.ctrl.check_start(0.0, self.ekf.x, obstacles)
        except (StartupError, StaleTrackError) as exc:
            self._set_abort(ExitCode.WATCHDOG, f"cannot start the mission: {exc}")
            return
        self._stage("mission start", f"time_boot_ms {t_ms} is t = 0")

    # ------------------------------------------------------------------------------------ one step
    def _estimate_sound(self, t: float) -> bool:
        """The estimate must be sound before anything is computed from it."""
        wd = self.cfg.watchdog
        ok, why = self.ekf.healthy(wd.max_position_sigma_m, wd.max_angle_sigma_rad)
        if not ok:
            self._set_abort(ExitCode.WATCHDOG, f"estimator diverged at t = {t:.3f} s: {why}")
            return False
        c = self.ekf.counters
        for kind, run in (("position", c.consecutive_gated_position), ("attitude", c.consecutive_gated_attitude)):
            if run >= wd.max_consecutive_gated:
                self._set_abort(
                    ExitCode.WATCHDOG,
                    f"estimator rejected {run} {kind} measurements in a row (t = {t:.3f} s, limit "
                    f"watchdog.max_consecutive_gated {wd.max_consecutive_gated})",
                )
                return False
        return True

    def _compensated_state(self, x_est: np.ndarray, t_vehicle_s: float, compensate: bool) -> tuple[np.ndarray, float]:
        """Dead-time compensation: this setpoint acts from T + D (D the measured round trip, whole periods), so
        the controller acts on the state predicted to then with the inputs already in flight. Returns (x, D)."""
        n_comp = self.rtt.periods if (self.rtt is not None and compensate) else 0
        comp_s = n_comp * self.cfg.period_s
        if not n_comp:
            return x_est, 0.0
        x = np.array(self.inputs.predict(tuple(float(v) for v in x_est), t_vehicle_s, t_vehicle_s + comp_s,
                                         self.cfg.period_s, self.model))
        self.comp_periods_max = max(self.comp_periods_max, n_comp)
        return x, comp_s

    def _reference_at(self, t_c: float, x: np.ndarray):
        if self._brake is not None:
            return self._brake.ref.sample(t_c)  # giving up: stop where we are, the barrier rows still on
        if t_c > self.scenario.duration_s and self.cfg.session.end_action == "park":
            return self._park_ref(x).sample(t_c)  # the park end action: the CBF stays on, the reference moves away
        if t_c > self.scenario.duration_s and self._hover_ref is not None:
            return self._hover_ref.sample(t_c)  # the hover end action: the CBF stays on, the reference stops
        return self.reference.sample(t_c)

    def _control_step(self, t_ms: int, sample: AttitudeSample, arrival_ns: int, ekf_ns: int, interval_ms: int | None,
                      t_override_s: float | None = None) -> None:
        t_vehicle_s = self._vt(t_ms)
        t = (t_ms - self.mission_t0_ms) / 1000.0 if t_override_s is None else t_override_s  # type: ignore[operator]
        if not self._estimate_sound(t):
            return
        x_est = self.ekf.x
        x, comp_s = self._compensated_state(x_est, t_vehicle_s, t_override_s is None)
        t_c = t + comp_s
        try:
            obstacles = self._obstacle_states(t_c, t_vehicle_s + comp_s)
        except StaleTrackError as exc:
            self._set_abort(ExitCode.WATCHDOG, f"obstacle track stale: {exc}")
            return
        ref = self._reference_at(t_c, x)
        # px4 (actuator envelope): the QP's and the fallback's F_max is what the link delivers at full command
        # (thrust map with the hover estimate), less the tilt compensation this step will apply
        oop = self.actuator.oop
        tilt_env = (tilt_compensation(sample.thrust_lateral, oop.max_tilt_compensation)
                    if oop is not None and self._last_pos is not None else 1.0)
        f_full = self.actuator.thrust.force_n(1.0)
        k_hold = self.actuator.interval_periods(interval_ms, self._period_ms)
        # the rate-loop inverse's rate step bound (rate_loop.max_rate_step_rad_s) caps the moment it can ask for
        m_env = min(self.model.max_moment_nm, self.actuator.moment_envelope_nm(k_hold))
        if self.model.moment_arm_m > 0.0:
            # the moment the rotors can add at the thrust they now give (the last setpoint's, through the
            # thrust map; the hover thrust before the first): |M| <= arm min(F, F_max - F)
            f_now = self._last_total_thrust_n if self._last_total_thrust_n is not None else self.model.hover_thrust_n
            m_env = thrust_limited_moment_nm(self.model.moment_arm_m, f_now, f_full, m_env)
        self.ctrl.set_envelope(f_full / tilt_env, m_env)
        c0 = time.perf_counter_ns()
        try:
            res = self.ctrl.step(t_c, x, ref, obstacles)
        except (ValueError, ArithmeticError) as exc:  # never fly what a failed step left behind
            self._set_abort(ExitCode.WATCHDOG, f"controller step failed at t = {t:.3f} s: {exc}")
            return
        ctrl_ns = time.perf_counter_ns() - c0
        F, M = res.thrust_n, res.moment_nm
        if not (math.isfinite(F) and math.isfinite(M)):
            self._set_abort(ExitCode.WATCHDOG, f"controller returned a non-finite input at t = {t:.3f} s: F={F}, M={M}")
            return
        q = -float(x[5])
        pos = self._last_pos
        act = self.actuator.command(F, M, q, sample, pos, k_hold)
        send_start_ns = now_ns()
        self._sent(t_ms, act.roll_rate_rad_s, act.pitch_rate_rad_s, act.yaw_rate_rad_s, act.thrust)
        sent_ns = now_ns()
        # --- after the send: bookkeeping, not in the latency path
        self._after_send(t_ms, t_override_s, sample, pos, act, q, comp_s)
        lat = self._record_latency(arrival_ns, send_start_ns, sent_ns, ctrl_ns, ekf_ns)
        self._log_step(t, t_ms, x, x_est, ref, res, obstacles, act, sample, pos, comp_s, lat)
        self._step_watchdogs(t, res)
        # idle time until the next period: predict to it now, out of the next period's latency path
        self.ekf.prepare(self._vt(t_ms + self._period_ms))

    def _after_send(self, t_ms: int, t_override_s, sample: AttitudeSample, pos: PositionSample | None, act, q: float,
                    comp_s: float) -> None:
        """The input the vehicle applies from T + D on goes to the schedule and the estimator; the hover-thrust
        estimator's window; the out-of-plane maxima."""
        t_vehicle_s = self._vt(t_ms)
        self.thrust_clips += int(act.clipped)
        F_in, M_in = self.actuator.applied_input(act, q)
        self._last_total_thrust_n = self.actuator.thrust.force_n(act.thrust)
        t_apply = self.inputs.add(t_vehicle_s + comp_s, F_in, M_in, act.thrust)
        self.ekf.apply_input(t_apply, F_in, M_in)
        if pos is not None:
            self.max_abs_lateral_m = max(self.max_abs_lateral_m, abs(pos.lateral_m))
        self.max_abs_roll_rad = max(self.max_abs_roll_rad, abs(sample.roll_rad))
        if self.hover is not None:
            # px4: fed at the position sample's own time (its stream is stamped apart from ATTITUDE's); the
            # estimator skips a sample it has seen, and a stale one (no position for 2 periods) restarts it
            t_pos_s = self._vt(pos.time_boot_ms) if pos is not None else -math.inf
            if t_override_s is None and t_vehicle_s - t_pos_s <= 2.0 * self.cfg.period_s:
                self.hover.add(t_pos_s, pos.vy_m_s, sample.thrust_up, self.inputs.command_at(t_pos_s))
                self.actuator.thrust.scale_n = self.hover.scale_n
            else:
                self.hover.restart()  # before the mission (or a step without its position sample): no window

    def _record_latency(self, arrival_ns: int, send_start_ns: int, sent_ns: int, ctrl_ns: int,
                        ekf_ns: int) -> tuple[float, float, float, bool]:
        latency_us = (sent_ns - arrival_ns) / 1000.0
        queue_us = (self._handler_ns - arrival_ns) / 1000.0 if self._handler_ns else 0.0
        send_us = (sent_ns - send_start_ns) / 1000.0
        late = latency_us > self.cfg.watchdog.late_step_fraction * self.cfg.period_s * 1e6
        self.late_steps += int(late)
        self.latencies_us.append(latency_us)
        self.handler_latencies_us.append(latency_us - queue_us)
        self.ctrl_us.append(ctrl_ns / 1000.0)
        self.ekf_us.append(ekf_ns / 1000.0)
        return latency_us, queue_us, send_us, late

    def _log_step(self, t, t_ms, x, x_est, ref, res, obstacles, act, sample, pos, comp_s, lat) -> None:
        latency_us, queue_us, send_us, late = lat
        row = [t, t_ms, *x_est.tolist(), *self.ekf.variances(), ref.position_m[0], ref.position_m[1], ref.velocity_m_s[0],
               ref.velocity_m_s[1], res.thrust_n, res.moment_nm, act.thrust, act.pitch_rate_rad_s,
               act.roll_rate_rad_s, act.yaw_rate_rad_s, res.status.value, int(res.fallback),
               res.max_cbf_residual, res.min_cbf_margin, res.clf_slack, res.theta_c_rad]
        for ob, h, g in zip(obstacles, res.h, res.g_hat):
            clr = math.hypot(x[0] - ob.center_m[0], x[1] - ob.center_m[1]) - ob.radius_m
            row += [h, g, ob.center_m[0], ob.center_m[1], clr]
        row += [self.ctrl_us[-1], self.ekf_us[-1], queue_us, send_us, latency_us, int(late)]
        scale = self.actuator.thrust.scale_n
        row += [pos.lateral_m if pos is not None else 0.0, sample.roll_rad, sample.yaw_error_rad, scale,
                self.actuator.hover_thrust_of(scale), comp_s, res.stall, res.position_barrier]
        self.steplog.add(tuple(row))  # a tuple of numbers: untracked by the cyclic collector

    def _step_watchdogs(self, t: float, res) -> None:
        wd = self.cfg.watchdog
        if self._brake is not None:
            self._brake_step(t, res)
            return
        if res.status is not StepStatus.SOLVED or res.fallback:
            self._consecutive_infeasible += 1
            if self._consecutive_infeasible >= wd.max_consecutive_infeasible:
                self._give_up(t, ExitCode.WATCHDOG,
                              f"controller infeasible/unverified {self._consecutive_infeasible} steps in a row (t = "
                              f"{t:.3f} s, status {res.status.value}, limit {wd.max_consecutive_infeasible})")
        else:
            self._consecutive_infeasible = 0
        if t >= self._flight_end_s and self._brake is None:
            self.mission_done = True

    # ------------------------------------------------------------------------------------ giving up safely
    def _give_up(self, t: float, code: ExitCode, reason: str) -> None:
        """The mission cannot go on, but the estimate is sound (it was checked before this step): first stop
        where we are, with the controller and its barrier rows still flying (``watchdog.brake_before_hold_s``
        of mission time at most), then the abort and the autopilot's hold. With 0: the abort at once."""
        bs = self.cfg.watchdog.brake_before_hold_s
        if bs <= 0.0:
            self._set_abort(code, reason)
            return
        x = self.ekf.x
        ref = StopRef(t, (float(x[0]), float(x[1])), (float(x[3]), float(x[4])), BRAKE_DECEL_M_S2)
        self._brake = BrakeState(t, t + bs, code, reason, ref, math.hypot(float(x[3]), float(x[4])))
        log.warning("giving up (%s): braking from (%.2f, %.2f) m at %.2f m/s with the barrier on (tau %.2f s), "
                    "at most %g s, then hold", reason, float(x[0]), float(x[1]), self._brake.start_speed_m_s,
                    ref.tau_s, bs)

    def _brake_step(self, t: float, res) -> None:
        """Braking: done once the estimate is at rest and level (BRAKE_* below), or at its time bound, or at
        once when a step is infeasible or unverified (the fallback's input is not a brake: hand over)."""
        b = self._brake
        x = self.ekf.x
        speed = math.hypot(float(x[3]), float(x[4]))
        still = speed < BRAKE_STOP_SPEED_M_S and abs(float(x[2])) < BRAKE_LEVEL_RAD \
            and abs(float(x[5])) < BRAKE_LEVEL_RATE_RAD_S
        unverified = res.status is not StepStatus.SOLVED or res.fallback
        if still or unverified or t >= b.until_s:
            b.end_s, b.end_speed_m_s, b.stopped = t, speed, still
            how = ("at rest and level" if still else f"infeasible again, {speed:.2f} m/s" if unverified
                   else f"time bound reached, {speed:.2f} m/s")
            self._set_abort(b.code, f"{b.reason}; braked {t - b.start_s:.2f} s first ({how})")
