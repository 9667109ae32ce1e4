"""The companion's flight: session hand-shake, the control loop, watchdogs, the end action, the logs.

One thread. The link is pumped (select on its fd with a timeout, then read and dispatch everything
there) by every wait, so the loop answers each ATTITUDE with exactly one SET_ATTITUDE_TARGET from the
first telemetry on, also while the session waits for an ACK or a HEARTBEAT (docs/interfaces.md).

Per vehicle period T (all messages stamped with the same time_boot_ms): obstacle LOCAL_POSITION_NED →
tracker; vehicle LOCAL_POSITION_NED → EKF position update (its prediction runs here, before the trigger);
ATTITUDE → EKF attitude update → controller → SET_ATTITUDE_TARGET(time_boot_ms = T).

Before mission start the vehicle holds its initial state: the EKF runs in held mode and the setpoint is
neutral (hover thrust, zero rates); the controller does not run. Mission time zero is the time_boot_ms of
the first ATTITUDE received after a HEARTBEAT that shows OFFBOARD. From then on each step records the
(F, M) it sent as the input the EKF predicts with.

Take-over (a companion restarted mid-flight): if the vehicle is already armed when first heard, this
session never arms or disarms it, follows its measurements before its own mission start (not held),
switches it to hold first if it is still in OFFBOARD, then starts up as usual; see ``_take_over``.

Exit codes (companion/exit_codes.py) and the state each ends in:
- NO_HEARTBEAT (4): the vehicle was never heard within ``session.heartbeat_timeout_s``; nothing was sent.
- TELEMETRY (6): at start-up a stream (ATTITUDE, LOCAL_POSITION_NED, a moving obstacle's stream) is
  missing or slower than ``min_rate_fraction`` of the requested rate; never armed, streaming stopped.
- REFUSED (5): arming or OFFBOARD refused (negative ACK) or not confirmed by HEARTBEAT; a vehicle that
  was armed by us is disarmed again; streaming stopped.
- WATCHDOG (7): after start-up, telemetry stale (wall clock), heartbeat lost, estimator divergence,
  repeated infeasibility, a stale obstacle track, or the vehicle leaving OFFBOARD: hold is requested,
  streaming stops at once, a STATUSTEXT says why (on the link and in the log).
- OK (0): the mission ran for ``duration_s`` and the end action (hold, or hold then land and disarm)
  was confirmed; or SIGINT/SIGTERM asked to stop: hold (confirmed if the vehicle answers), stop streaming.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from companion.config.companion import CompanionConfig
from companion.config.scenario import Scenario
from companion.control.barrier import ObstacleState
from companion.control.controller import SequentialController, StartupError, StepStatus
from companion.control.outofplane import out_of_plane_rates_axes, tilt_compensation
from companion.control.park import Disk, LineRef, ParkPoint, park_point
from companion.control.reference import SetpointRef, reference_from_scenario
from companion.estimation.ekf import EkfConfig, PlanarEKF
from companion.estimation.delay import InputSchedule, RoundTripEstimator
from companion.estimation.hover import HoverEstimatorConfig, HoverThrustEstimator, thrust_curve_inverse
from companion.estimation.tracker import ObstacleTracker, StaleTrackError, TrackerConfig
from companion.exit_codes import ExitCode
from companion.mavlink.link import MSG_ID_ATTITUDE, MSG_ID_LOCAL_POSITION_NED, Link, LinkConfig, now_ns
from companion.mavlink.session import OffboardSession, SessionError, check_thrust_params
from companion.mavlink.telemetry import AttitudeSample, PositionSample, VehicleHeartbeat
from companion.runtime.steplog import settle_time_s
from companion.model.params import ModelParams
from companion.runtime.setpoint import RateLoopInverse, ThrustMapper
from companion.runtime.steplog import StepLog, percentile, write_summary

log = logging.getLogger(__name__)

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_INFO = 6
SETTLE_RADIUS_M = 0.05
PARK_SPEED_M_S = 1.0  # the park end action's reference speed to the park point
_MAV_CMD_DO_SET_MODE = 176
_MAV_RESULT_ACCEPTED = 0


class StopRequested(Exception):
    """SIGINT / SIGTERM: end the session safely and exit 0."""


class FlightAbort(Exception):
    def __init__(self, code: ExitCode, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


@dataclass
class FlightResult:
    code: ExitCode
    message: str
    summary: dict


class _StreamStats:
    """Distinct vehicle timestamps of one stream, for the rate check and the staleness watchdog."""

    def __init__(self) -> None:
        self.count = 0
        self.last_ms: int | None = None
        self.last_wall_s: float | None = None
        self.window_start_ms: int | None = None
        self.window_count = 0

    def seen(self, t_ms: int, wall_s: float) -> None:
        self.last_wall_s = wall_s
        if t_ms != self.last_ms:
            self.count += 1
            self.last_ms = t_ms
            if self.window_start_ms is None:
                self.window_start_ms = t_ms  # the window starts at its first sample
                self.window_count = 0
            else:
                self.window_count += 1

    def open_window(self) -> None:
        """Measure from the next sample on (samples before the rate request took effect do not count)."""
        self.window_start_ms = None
        self.window_count = 0

    def rate_hz(self) -> float:
        """Samples per second of vehicle time over the window: (n − 1) intervals over their span."""
        if self.window_start_ms is None or self.last_ms is None or self.last_ms <= self.window_start_ms:
            return 0.0
        return self.window_count / ((self.last_ms - self.window_start_ms) / 1000.0)


class FlightRunner:
    """Flies ``scenario`` over the link described by ``config`` with ``controller``.

    ``stop_requested`` is polled from the loop (the CLI sets it from SIGINT / SIGTERM).
    """

    def __init__(
        self,
        scenario: Scenario,
        config: CompanionConfig,
        controller: SequentialController,
        model: ModelParams,
        out_dir: str | Path,
        *,
        connect: str | None = None,
        cbf_enabled: bool = True,
        stop_requested: Callable[[], bool] = lambda: False,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scenario = scenario
        self.cfg = config
        self.ctrl = controller
        self.model = model
        self.out_dir = Path(out_dir)
        self.cbf_enabled = cbf_enabled
        self.stop_requested = stop_requested
        self.clock = wall_clock
        self.reference = reference_from_scenario(scenario.reference)
        moving = scenario.moving_obstacles
        self.link = Link(
            LinkConfig(
                connect=connect or config.link.connect,
                source_system=config.link.source_system,
                source_component=config.link.source_component,
                target_system=config.link.target_system,
                target_component=config.link.target_component,
                obstacle_sysids=tuple(int(o.mavlink_sysid) for o in moving),  # type: ignore[arg-type]
                heartbeat_rate_hz=config.link.heartbeat_rate_hz,
                spin_s=config.link.spin_s,
                signing_key=config.link.signing_key,
                signing_link_id=config.link.signing_link_id,
                require_signing=config.link.require_signing,
                plane_heading_rad=config.plane.heading_rad,
                plane_offset_m=config.plane.offset_m,
            ),
            self,
            wall_clock,
        )
        self.session = OffboardSession(
            self.link, self._pump, wall_clock, config.session.command_timeout_s, config.session.command_attempts,
            ardupilot_guided_mode=config.autopilot.ardupilot_guided_mode,
            ardupilot_hold_mode=config.autopilot.ardupilot_hold_mode,
        )
        self.profile: str | None = None
        self.autopilot_params: dict[str, float] = {}
        self.thrust_params: dict[str, float] = {}  # the autopilot's thrust parameters as read (check_thrust_params)
        e = config.estimator
        self.ekf = PlanarEKF(
            EkfConfig(
                mass_kg=model.mass_kg,
                inertia_kg_m2=model.inertia_kg_m2,
                gravity_m_s2=model.gravity_m_s2,
                position_sigma_m=e.position_sigma_m,
                velocity_sigma_m_s=e.velocity_sigma_m_s,
                angle_sigma_rad=e.angle_sigma_rad,
                angle_rate_sigma_rad_s=e.angle_rate_sigma_rad_s,
                accel_noise_m_s2=e.accel_noise_m_s2,
                angular_accel_noise_rad_s2=e.angular_accel_noise_rad_s2,
                gate_chi2_position=e.gate_chi2_position,
                gate_chi2_attitude=e.gate_chi2_attitude,
                max_predict_step_s=config.period_s,
            )
        )
        self.ekf.set_held(e.held_before_mission)
        t = config.tracker
        tcfg = TrackerConfig(
            position_sigma_m=t.position_sigma_m,
            velocity_sigma_m_s=t.velocity_sigma_m_s,
            jerk_noise_m_s3=t.jerk_noise_m_s3,
            stale_after_s=t.stale_after_s,
            gate_chi2=t.gate_chi2,
            reacquire_after_gated=t.reacquire_after_gated,
        )
        self.trackers = {int(o.mavlink_sysid): ObstacleTracker(int(o.mavlink_sysid), tcfg) for o in moving}  # type: ignore[arg-type]
        self._period_ms = int(round(1000.0 * config.period_s))
        self.rate_inverse = RateLoopInverse(model.inertia_kg_m2, config.tau_s, config.period_s, model.max_moment_nm)
        tm = config.thrust_map
        self.thrust = ThrustMapper(tm.scale_n(model.mass_kg, model.gravity_m_s2), tm.curve_factor)
        he = config.hover_estimator
        self.hover = HoverThrustEstimator(HoverEstimatorConfig(
            mass_kg=model.mass_kg, gravity_m_s2=model.gravity_m_s2, curve_factor=tm.curve_factor,
            initial_scale_n=self.thrust.scale_n, initial_sigma_fraction=he.initial_sigma_fraction,
            process_noise_fraction_per_sqrt_s=he.process_noise_fraction_per_sqrt_s,
            velocity_sigma_m_s=e.velocity_sigma_m_s, accel_noise_m_s2=he.accel_noise_m_s2, window_s=he.window_s,
            gate_chi2=he.gate_chi2,
        )) if tm.estimate_hover else None
        self.initial_hover_thrust = self._hover_thrust_of(self.thrust.scale_n)
        o = config.out_of_plane
        self.oop = dataclasses.replace(o.gains, gravity_m_s2=model.gravity_m_s2) if o.enabled else None
        self.max_abs_lateral_m = 0.0
        self.max_abs_roll_rad = 0.0
        lc = config.latency
        self.rtt = RoundTripEstimator(config.period_s, lc.max_delay_s, lc.window) if lc.enabled else None
        self.inputs = InputSchedule((model.hover_thrust_n, 0.0), lc.max_delay_s + 4.0 * config.period_s,
                                    self.thrust.normalised(model.hover_thrust_n)[0])
        self._timesync_period_s = 1.0 / lc.timesync_rate_hz
        self._next_timesync_s = 0.0
        self._timesync_out: dict[int, int] = {}
        self.comp_periods_max = 0
        self.timesync_sent = 0
        # Inside one poll every datagram waiting is read; only the newest ATTITUDE is answered when it is done,
        # so that a loop that fell behind (a starved process) catches up instead of computing stale steps.
        self._in_poll = False
        self._pending_answer: tuple[AttitudeSample, int, int, bool] | None = None
        self.skipped_stale = 0
        self.steplog = StepLog([o.id for o in scenario.obstacles])
        self._static_states = [
            ObstacleState(o.id, (float(o.center_m[0]), float(o.center_m[1])), radius_m=float(o.radius_m))
            if o.kind == "static" and o.center_m is not None else None
            for o in scenario.obstacles
        ]

        # loop state
        self.streaming = True
        self.abort: tuple[ExitCode, str] | None = None
        self._ending = False
        self.pos_stats = _StreamStats()
        self.att_stats = _StreamStats()
        self._pending_pos: PositionSample | None = None
        self._last_answered_ms: int | None = None
        self.first_setpoint_ms: int | None = None
        self.latest_ms: int | None = None
        self._offboard_commanded = False
        self._offboard_seen = False
        self.mission_t0_ms: int | None = None
        self.mission_done = False
        self._hover_ref: SetpointRef | None = None
        self._flight_end_s = scenario.duration_s
        if config.session.end_action == "hover":
            end = self.reference.sample(scenario.duration_s)
            self._hover_ref = SetpointRef(end.position_m[0], end.position_m[1])
        if config.session.end_action in ("hover", "park"):
            self._flight_end_s = scenario.duration_s + config.session.hover_s
        self.park: ParkPoint | None = None
        # where each moving obstacle was seen (vehicle time, every 0.1 s): the park end action avoids all of it
        self._seen: dict[int, list[tuple[float, float]]] = {int(o.mavlink_sysid): [] for o in moving}  # type: ignore[arg-type]
        self._seen_next_s: dict[int, float] = {}
        self._streams_established = False
        self._consecutive_infeasible = 0
        self._armed_by_us = False
        self.took_over = False  # the vehicle was already armed when this session first heard it
        self._last_pos: PositionSample | None = None
        self._ekf_ns = 0
        self._handler_ns = 0
        self.latencies_us: list[float] = []  # kernel receive timestamp of the ATTITUDE -> sendto returned
        self.handler_latencies_us: list[float] = []  # start of the ATTITUDE's handling -> sendto returned
        self.ctrl_us: list[float] = []
        self.ekf_us: list[float] = []
        self.late_steps = 0
        self.thrust_clips = 0
        self.setpoints_sent = 0
        self.exit_reason = ""

    # ------------------------------------------------------------------------------------ link handler
    def on_heartbeat(self, hb: VehicleHeartbeat, wall_s: float) -> None:
        self.session.on_heartbeat(hb, wall_s)
        if self._offboard_commanded and hb.offboard:
            self._offboard_seen = True
        if self.mission_t0_ms is not None and not self._ending and not hb.offboard and self.abort is None:
            self._set_abort(ExitCode.WATCHDOG, f"vehicle left OFFBOARD during the mission (now {hb.mode_name()})")

    def on_command_ack(self, command: int, result: int) -> None:
        self.session.on_command_ack(command, result)
        # The vehicle acknowledges the OFFBOARD switch at the moment it changes mode, beside the HEARTBEAT that
        # shows it. Either one starts the mission, so that one lost datagram cannot leave the vehicle flying
        # the neutral pre-mission setpoint in OFFBOARD; the session still confirms the mode from a HEARTBEAT.
        if command == _MAV_CMD_DO_SET_MODE and result == _MAV_RESULT_ACCEPTED and self._offboard_commanded \
                and not self._ending:
            self._offboard_seen = True

    def on_statustext(self, severity: int, text: str) -> None:
        self.session.on_statustext(severity, text)

    def on_timesync(self, tc1_ns: int, ts1_ns: int) -> None:
        """An answer to one of our TIMESYNC requests: ts1 = the vehicle time T we sent it beside, tc1 = the
        vehicle's clock when it arrived: the round trip in vehicle time."""
        if self.rtt is not None and self._timesync_out.pop(ts1_ns, None) is not None:
            self.rtt.add((tc1_ns - ts1_ns) / 1e9)

    def _maybe_timesync(self, T: int) -> None:
        """A TIMESYNC request every 1/timesync_rate_hz (wall), ts1 = T in ns of the vehicle clock."""
        if self.rtt is None:
            return
        now = self.clock()
        if now < self._next_timesync_s:
            return
        self._next_timesync_s = now + self._timesync_period_s
        ts1 = T * 1_000_000
        if len(self._timesync_out) > 64:
            self._timesync_out.clear()  # answers that never came
        self._timesync_out[ts1] = T
        self.link.timesync_request(ts1)
        self.timesync_sent += 1

    def on_param_value(self, name: str, value: float, param_type: int) -> None:
        self.session.on_param_value(name, value, param_type)

    def on_obstacle(self, sysid: int, sample: PositionSample, wall_s: float) -> None:
        tr = self.trackers.get(sysid)
        if tr is not None:
            t_s = sample.time_boot_ms / 1000.0
            tr.update(t_s, sample.x_m, sample.y_m, sample.vx_m_s, sample.vy_m_s)
            if self.mission_t0_ms is not None and t_s >= self._seen_next_s.get(sysid, 0.0):
                self._seen_next_s[sysid] = t_s + 0.1
                self._seen[sysid].append((sample.x_m, sample.y_m))

    def _park_ref(self, x) -> LineRef:
        """The park end action's setpoint, chosen once when the mission ends (companion/control/park.py)."""
        if self.park is None:
            disks = [Disk(float(o.center_m[0]), float(o.center_m[1]), float(o.radius_m))
                     for o in self.scenario.obstacles if o.kind == "static" and o.center_m is not None]
            for o in self.scenario.moving_obstacles:
                disks += [Disk(px, py, float(o.radius_m)) for px, py in self._seen[int(o.mavlink_sysid)]]  # type: ignore[arg-type]
            dur = self.scenario.duration_s
            area = [(float(x[0]), float(x[1]))]
            area += [self.reference.sample(dur * k / 50.0).position_m for k in range(51)]
            ground = self.scenario.ground_y_m
            self.park = park_point(area, disks, min_y_m=None if ground is None else float(ground) + 1.0)
            log.info("park end action: flying to (%.2f, %.2f), %.2f m from every obstacle and every position a "
                     "moving obstacle was seen at", self.park.x_m, self.park.y_m, self.park.clearance_m)
            self._park_line = LineRef((float(x[0]), float(x[1])), (self.park.x_m, self.park.y_m), dur, PARK_SPEED_M_S)
        return self._park_line

    def on_position(self, sample: PositionSample, wall_s: float) -> None:
        self.pos_stats.seen(sample.time_boot_ms, wall_s)
        self._note_time(sample.time_boot_ms)
        self._last_pos = sample
        if not self.ekf.initialised:
            self._pending_pos = sample
            return
        t0 = time.perf_counter_ns()
        self.ekf.update_position(sample.time_boot_ms / 1000.0, sample.x_m, sample.y_m, sample.vx_m_s, sample.vy_m_s)
        self._ekf_ns = time.perf_counter_ns() - t0

    def on_attitude(self, sample: AttitudeSample, wall_s: float, arrival_ns: int) -> None:
        self._handler_ns = now_ns()
        self.att_stats.seen(sample.time_boot_ms, wall_s)
        self._note_time(sample.time_boot_ms)
        t_s = sample.time_boot_ms / 1000.0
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
        else:
            t0 = time.perf_counter_ns()
            self.ekf.update_attitude(t_s, sample.theta_rad, sample.theta_rate_rad_s)
            ekf_ns = time.perf_counter_ns() - t0 + self._ekf_ns
            self._ekf_ns = 0
        if self.streaming and self.abort is None and self.link.can_send:
            if self._in_poll:
                if self._pending_answer is not None:
                    self.skipped_stale += 1  # a newer period is here: the older one is not answered
                # with whether OFFBOARD had been seen when it arrived: mission time zero is the first ATTITUDE
                # received after that HEARTBEAT, not one read before it in the same poll
                self._pending_answer = (sample, arrival_ns, ekf_ns, self._offboard_seen)
            else:
                self._answer(sample, arrival_ns, ekf_ns)

    def _flush_answer(self) -> None:
        pending, self._pending_answer = self._pending_answer, None
        if pending is not None and self.streaming and self.abort is None and self.link.can_send:
            self._answer(*pending)

    def _note_time(self, t_ms: int) -> None:
        if self.latest_ms is None or t_ms > self.latest_ms:
            self.latest_ms = t_ms

    # ------------------------------------------------------------------------------------ one step
    def _answer(self, sample: AttitudeSample, arrival_ns: int, ekf_ns: int, offboard_seen: bool | None = None) -> None:
        """``offboard_seen``: whether OFFBOARD had been seen when this ATTITUDE arrived (None: now)."""
        T = sample.time_boot_ms
        seen = self._offboard_seen if offboard_seen is None else offboard_seen
        if T == self._last_answered_ms:
            return  # exactly one setpoint per telemetry period
        if self._last_answered_ms is not None and T < self._last_answered_ms:
            return  # an old ATTITUDE arriving late: its period has been answered
        self._last_answered_ms = T
        # The TIMESYNC goes out before this period's setpoint: a vehicle that applies a setpoint over the period
        # it answers (the bundled one, also in lockstep) then reports tc1 = T when there is no delay.
        self._maybe_timesync(T)
        if self.mission_t0_ms is None and seen:
            self._start_mission(T)
            if self.abort is not None:
                return
        if self.mission_t0_ms is None and self._offboard_commanded and self.ekf.initialised and not self._ending:
            # OFFBOARD requested, not yet seen: the vehicle may already be flying our setpoints (its HEARTBEAT and
            # ACK can be lost together), so fly the controller at mission time 0, never the neutral setpoint.
            self._control_step(T, sample, arrival_ns, ekf_ns, t_override_s=0.0)
            return
        if self.mission_t0_ms is None or not self.ekf.initialised:
            thrust, _ = self.thrust.normalised(self.model.hover_thrust_n)
            self.link.send_setpoint(T, 0.0, 0.0, 0.0, thrust)
            self.setpoints_sent += 1
            if self.first_setpoint_ms is None:
                self.first_setpoint_ms = T
            return
        self._control_step(T, sample, arrival_ns, ekf_ns)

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
        return out

    def _start_mission(self, T: int) -> None:
        self.mission_t0_ms = T
        self.ekf.set_held(False)
        self.ctrl.reset()
        try:
            obstacles = self._obstacle_states(0.0, T / 1000.0)
            self.ctrl.check_start(0.0, self.ekf.x, obstacles)
        except (StartupError, StaleTrackError) as exc:
            self._set_abort(ExitCode.WATCHDOG, f"cannot start the mission: {exc}")
            return
        log.info("mission start: time_boot_ms %d is t = 0", T)

    def _control_step(self, T: int, sample: AttitudeSample, arrival_ns: int, ekf_ns: int,
                      t_override_s: float | None = None) -> None:
        t_vehicle_s = T / 1000.0
        t = (T - self.mission_t0_ms) / 1000.0 if t_override_s is None else t_override_s  # type: ignore[operator]
        wd = self.cfg.watchdog
        # The estimate must be sound before anything is computed from it.
        ok, why = self.ekf.healthy(wd.max_position_sigma_m, wd.max_angle_sigma_rad)
        if not ok:
            self._set_abort(ExitCode.WATCHDOG, f"estimator diverged at t = {t:.3f} s: {why}")
            return
        if self.ekf.counters.consecutive_gated >= wd.max_consecutive_gated:
            self._set_abort(
                ExitCode.WATCHDOG,
                f"estimator rejected {self.ekf.counters.consecutive_gated} measurements in a row (t = {t:.3f} s)",
            )
            return
        x_est = self.ekf.x
        # Dead-time compensation: this setpoint acts from T + D (D the measured round trip, whole periods), so
        # the controller acts on the state predicted to then with the inputs already in flight, at time t + D.
        n_comp = self.rtt.periods if (self.rtt is not None and t_override_s is None) else 0
        comp_s = n_comp * self.cfg.period_s
        if n_comp:
            x = np.array(self.inputs.predict(tuple(float(v) for v in x_est), t_vehicle_s, t_vehicle_s + comp_s,
                                             self.cfg.period_s, self.model))
            self.comp_periods_max = max(self.comp_periods_max, n_comp)
        else:
            x = x_est
        t_c = t + comp_s
        try:
            obstacles = self._obstacle_states(t_c, t_vehicle_s + comp_s)
        except StaleTrackError as exc:
            self._set_abort(ExitCode.WATCHDOG, f"obstacle track stale: {exc}")
            return
        if t_c > self.scenario.duration_s and self.cfg.session.end_action == "park":
            ref = self._park_ref(x).sample(t_c)  # the park end action: the CBF stays on, the reference moves away
        elif t_c > self.scenario.duration_s and self._hover_ref is not None:
            ref = self._hover_ref.sample(t_c)  # the hover end action: the CBF stays on, the reference stops
        else:
            ref = self.reference.sample(t_c)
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
        q_sp = self.rate_inverse.pitch_rate_setpoint(q, M)
        pos = self._last_pos
        p_sp = r_sp = 0.0
        tilt = 1.0
        if self.oop is not None and pos is not None:
            cmd = out_of_plane_rates_axes(self.oop, pos.lateral_m, pos.lateral_rate_m_s, sample.body_axes)
            p_sp, r_sp = cmd.roll_rate_rad_s, cmd.yaw_rate_rad_s
            tilt = tilt_compensation(sample.thrust_lateral, self.oop.max_tilt_compensation)
        thrust, clipped = self.thrust.normalised(F * tilt)
        send_start_ns = now_ns()
        self.link.send_setpoint(T, p_sp, q_sp, r_sp, thrust)
        sent_ns = now_ns()
        # --- after the send: bookkeeping, not in the latency path
        self.setpoints_sent += 1
        self.thrust_clips += int(clipped)
        # the input the vehicle applies from T + D on: clipped thrust (its in-plane part), the loop's mean moment
        F_in, M_in = self.thrust.force_n(thrust) / tilt, self.rate_inverse.mean_moment_nm(q, q_sp)
        t_apply = self.inputs.add(t_vehicle_s + comp_s, F_in, M_in, thrust)
        self.ekf.apply_input(t_apply, F_in, M_in)
        if pos is not None:
            self.max_abs_lateral_m = max(self.max_abs_lateral_m, abs(pos.lateral_m))
        self.max_abs_roll_rad = max(self.max_abs_roll_rad, abs(sample.roll_rad))
        if self.hover is not None:
            if t_override_s is None and pos is not None and pos.time_boot_ms == T:
                self.hover.add(t_vehicle_s, pos.vy_m_s, sample.thrust_up, self.inputs.command_at(t_vehicle_s))
                self.thrust.scale_n = self.hover.scale_n
            else:
                self.hover.restart()  # before the mission (or a step without its position sample): no window
        latency_us = (sent_ns - arrival_ns) / 1000.0
        queue_us = (self._handler_ns - arrival_ns) / 1000.0
        send_us = (sent_ns - send_start_ns) / 1000.0
        late = latency_us > self.cfg.watchdog.late_step_fraction * self.cfg.period_s * 1e6
        self.late_steps += int(late)
        self.latencies_us.append(latency_us)
        self.handler_latencies_us.append(latency_us - queue_us)
        self.ctrl_us.append(ctrl_ns / 1000.0)
        self.ekf_us.append(ekf_ns / 1000.0)
        var = self.ekf.covariance_diagonal()
        row = [t, T, *map(float, x_est), *map(float, var), ref.position_m[0], ref.position_m[1], ref.velocity_m_s[0],
               ref.velocity_m_s[1], F, M, thrust, q_sp, p_sp, r_sp, res.status.value, int(res.fallback),
               res.max_cbf_residual, res.min_cbf_margin, res.clf_slack, res.theta_c_rad]
        for ob, h, g in zip(obstacles, res.h, res.g_hat):
            clr = math.hypot(x[0] - ob.center_m[0], x[1] - ob.center_m[1]) - ob.radius_m
            row += [h, g, ob.center_m[0], ob.center_m[1], clr]
        row += [ctrl_ns / 1000.0, ekf_ns / 1000.0, queue_us, send_us, latency_us, int(late)]
        row += [pos.lateral_m if pos is not None else 0.0, sample.roll_rad, sample.yaw_error_rad, self.thrust.scale_n,
                self._hover_thrust_of(self.thrust.scale_n), comp_s]
        self.steplog.add(tuple(row))  # a tuple of numbers: untracked by the cyclic collector
        # --- watchdogs on this step
        if res.status is not StepStatus.SOLVED or res.fallback:
            self._consecutive_infeasible += 1
            if self._consecutive_infeasible >= wd.max_consecutive_infeasible:
                self._set_abort(
                    ExitCode.WATCHDOG,
                    f"controller infeasible/unverified {self._consecutive_infeasible} steps in a row (t = {t:.3f} s, "
                    f"status {res.status.value}, limit {wd.max_consecutive_infeasible})",
                )
        else:
            self._consecutive_infeasible = 0
        if t >= self._flight_end_s:
            self.mission_done = True
        # idle time until the next period: predict to it now, out of the next period's latency path
        self.ekf.prepare((T + self._period_ms) / 1000.0)

    def _hover_thrust_of(self, scale_n: float) -> float:
        return thrust_curve_inverse(min(1.0, self.model.mass_kg * self.model.gravity_m_s2 / scale_n),
                                    self.thrust.curve_factor)

    # ------------------------------------------------------------------------------------ pump, watchdogs
    def _set_abort(self, code: ExitCode, reason: str) -> None:
        if self.abort is None:
            self.abort = (code, reason)
            self.streaming = False  # stop at once: our setpoints are no longer trusted

    def _pump(self, timeout_s: float) -> None:
        self._in_poll = True
        try:
            self.link.poll(timeout_s)
        finally:
            self._in_poll = False
        self._flush_answer()
        if self._ending:
            return
        now = self.clock()
        wd = self.cfg.watchdog
        if self._streams_established and self.abort is None:
            for name, st in (("ATTITUDE", self.att_stats), ("LOCAL_POSITION_NED", self.pos_stats)):
                if st.last_wall_s is not None and now - st.last_wall_s > wd.telemetry_stale_s:
                    self._set_abort(
                        ExitCode.WATCHDOG,
                        f"telemetry stale: no {name} for {now - st.last_wall_s:.2f} s (limit {wd.telemetry_stale_s} s)",
                    )
                    break
            hb_wall = self.session.vehicle.heartbeat_wall_s
            if self.abort is None and hb_wall is not None and now - hb_wall > wd.heartbeat_lost_s:
                self._set_abort(
                    ExitCode.WATCHDOG, f"vehicle heartbeat lost for {now - hb_wall:.2f} s (limit {wd.heartbeat_lost_s} s)"
                )
        if self.abort is not None:
            raise FlightAbort(*self.abort)
        if self.stop_requested():
            raise StopRequested()

    # ------------------------------------------------------------------------------------ phases
    def _startup(self) -> None:
        s = self.cfg.session
        hb = self.session.wait_heartbeat(s.heartbeat_timeout_s)
        log.info("vehicle %d/%d heard: %s, %s", self.cfg.link.target_system, self.cfg.link.target_component,
                 hb.mode_name(), "armed" if hb.armed else "disarmed")
        self.profile = self.session.select_profile(self.cfg.autopilot.profile, hb)
        log.info("autopilot profile: %s (configured %s)", self.profile, self.cfg.autopilot.profile)
        self._check_autopilot_params()
        if hb.armed:
            self._take_over(hb)
        for name, mid in (("ATTITUDE", MSG_ID_ATTITUDE), ("LOCAL_POSITION_NED", MSG_ID_LOCAL_POSITION_NED)):
            res = self.session.set_message_interval(mid, self.cfg.rate_hz)
            if res != 0:
                log.warning("SET_MESSAGE_INTERVAL %s at %g Hz: %s (the received rate decides)", name,
                            self.cfg.rate_hz, "no ACK" if res is None else f"result {res}")
        # streams present?
        ok = self.session.wait_until(
            lambda: self.att_stats.count > 0 and self.pos_stats.count > 0 and self.ekf.initialised,
            s.telemetry_timeout_s,
        )
        if not ok:
            missing = [n for n, st in (("ATTITUDE", self.att_stats), ("LOCAL_POSITION_NED", self.pos_stats)) if st.count == 0]
            raise SessionError(
                ExitCode.TELEMETRY,
                f"telemetry missing: no {' and no '.join(missing) or 'usable sample pair'} from vehicle "
                f"{self.cfg.link.target_system}/{self.cfg.link.target_component} within {s.telemetry_timeout_s:g} s "
                f"(received: ATTITUDE {self.att_stats.count}, LOCAL_POSITION_NED {self.pos_stats.count})",
            )
        # rates, measured on the vehicle clock
        self.att_stats.open_window()
        self.pos_stats.open_window()
        start_ms = self.latest_ms or 0
        self.session.wait_until(
            lambda: (self.latest_ms or 0) - start_ms >= s.rate_check_s * 1000.0, s.telemetry_timeout_s
        )
        need = s.min_rate_fraction * self.cfg.rate_hz
        for name, st in (("ATTITUDE", self.att_stats), ("LOCAL_POSITION_NED", self.pos_stats)):
            r = st.rate_hz()
            if r < need:
                raise SessionError(
                    ExitCode.TELEMETRY,
                    f"telemetry too slow: {name} at {r:.1f} Hz on the vehicle clock, need >= {need:.1f} Hz "
                    f"({s.min_rate_fraction:g} x {self.cfg.rate_hz:g} Hz requested)",
                )
            log.info("%s rate %.1f Hz (vehicle clock)", name, r)
        self._streams_established = True
        # moving obstacles: their streams must be there before we fly
        if self.trackers:
            ok = self.session.wait_until(lambda: all(t.initialised for t in self.trackers.values()), s.telemetry_timeout_s)
            if not ok:
                missing = sorted(k for k, t in self.trackers.items() if not t.initialised)
                raise SessionError(
                    ExitCode.TELEMETRY,
                    f"telemetry missing: no LOCAL_POSITION_NED from moving obstacle sysid(s) {missing} (compid 196) "
                    f"within {s.telemetry_timeout_s:g} s",
                )
        # stream >= stream_before_offboard_s of vehicle time before asking for OFFBOARD
        self.session.wait_until(
            lambda: self.first_setpoint_ms is not None and self.latest_ms is not None
            and self.latest_ms - self.first_setpoint_ms >= s.stream_before_offboard_s * 1000.0,
            s.telemetry_timeout_s + s.stream_before_offboard_s * 10.0,
        )
        if self.first_setpoint_ms is None or (self.latest_ms or 0) - self.first_setpoint_ms < s.stream_before_offboard_s * 1000.0:
            raise SessionError(ExitCode.TELEMETRY, "could not stream setpoints for the required time before OFFBOARD")
        # the controller must be able to start from here (ĝ(0) ≥ 0, ĥ(0) > 0 per obstacle)
        try:
            self.ctrl.check_start(0.0, self.ekf.x, self._obstacle_states(0.0, (self.latest_ms or 0) / 1000.0))
        except (StartupError, StaleTrackError) as exc:
            raise SessionError(ExitCode.FAILURE, f"cannot start from the estimated state: {exc}") from None
        self.ctrl.reset()
        # Everything allocated so far is long-lived: keep it out of the collector's way for the flight
        # (done here, between two periods, not inside a step).
        gc.collect()
        gc.freeze()

    def _check_autopilot_params(self) -> None:
        """The profile's start-up parameter checks. ArduPilot reads SET_ATTITUDE_TARGET's thrust as a climb rate
        unless GUID_OPTIONS bit 3 (8) is set: refuse to fly without it. The offboard-loss failsafe timing (PX4
        COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT) is read for the log and the summary (one attempt, optional)."""
        if self.profile == "ardupilot" and self.cfg.autopilot.ardupilot_require_thrust_option:
            got = self.session.read_param("GUID_OPTIONS")
            if got is None:
                raise SessionError(
                    ExitCode.REFUSED,
                    "ArduPilot: no PARAM_VALUE for GUID_OPTIONS: cannot verify that thrust is read as thrust "
                    "(bit 3, value 8); refusing to fly",
                )
            opts = int(round(got[0]))
            self.autopilot_params["GUID_OPTIONS"] = float(opts)
            if not opts & 8:
                raise SessionError(
                    ExitCode.REFUSED,
                    f"ArduPilot: GUID_OPTIONS = {opts}: bit 3 (value 8) is not set, so the vehicle would read our "
                    f"thrust as a climb rate; refusing to fly. Set it on the vehicle (e.g. MAVProxy: param set "
                    f"GUID_OPTIONS {opts | 8}); it takes effect at once, no reboot needed",
                )
            log.info("ArduPilot GUID_OPTIONS = %d: thrust is read as thrust", opts)
        tm = self.cfg.thrust_map
        self.thrust_params = check_thrust_params(
            self.session, self.profile or "", curve_factor=tm.curve_factor, scale_n=self.thrust.scale_n,
            mass_kg=self.model.mass_kg, gravity_m_s2=self.model.gravity_m_s2, estimate_hover=tm.estimate_hover,
            hover_sigma_fraction=self.cfg.hover_estimator.initial_sigma_fraction)
        name = {"px4": "COM_OF_LOSS_T", "ardupilot": "GUID_TIMEOUT"}.get(self.profile or "")
        if name:
            attempts = self.session.command_attempts
            self.session.command_attempts = 1
            try:
                got = self.session.read_param(name)
            finally:
                self.session.command_attempts = attempts
            if got is not None:
                self.autopilot_params[name] = got[0]
                log.info("%s offboard-loss failsafe: %s = %g s", self.profile, name, got[0])
                if name == "GUID_TIMEOUT" and got[0] > 0.5:  # docs/sitl-ardupilot.md section 5
                    log.warning("GUID_TIMEOUT = %g s: if this process stops, ArduPilot flies our last body rates that "
                                "long (SITL: 3 s was a crash); set it to 0.3 s or less", got[0])
            else:
                log.warning("%s did not answer PARAM_REQUEST_READ %s: its offboard-loss timing is unknown",
                            self.profile, name)

    def _take_over(self, hb: VehicleHeartbeat) -> None:
        """The vehicle is already armed: a companion restarted mid-flight (or another one left it armed).

        It may be in the air: it is never disarmed by this session (``_armed_by_us`` stays False, so no
        safe stop disarms it), and it is not re-armed. Until this session's mission starts the vehicle moves
        under its own hold or land controller with inputs we do not know: the estimator is not held, and it
        is re-initialised from each period's measurements (on_attitude) instead of filtering with a model
        that does not apply (a kinematic prediction loses a braking vehicle at once). If it is still in
        OFFBOARD, it is switched to hold first, so that it does not fly the neutral pre-mission stream;
        then the usual start-up (rates, streaming, checks) and the switch to OFFBOARD follow, and the new
        mission's t = 0 is this session's OFFBOARD entry.
        """
        self.took_over = True
        self.ekf.set_held(False)
        log.warning("taking over an armed vehicle (%s): it will not be armed or disarmed by this session",
                    hb.mode_name())
        if hb.offboard:
            self.session.set_hold()  # before mission start: not a watchdog event

    def _arm_and_switch(self) -> None:
        hb = self.session.vehicle.heartbeat
        if not (hb and hb.armed):
            self.session.arm()
            self._armed_by_us = True
        # From the OFFBOARD request on, the vehicle may be moving before this side has seen the mode change
        # (a lost HEARTBEAT and ACK): let the estimator follow the measurements instead of holding it.
        self.ekf.set_held(False)
        self._offboard_commanded = True
        try:
            self.session.set_offboard()
        except SessionError:
            self._offboard_commanded = False
            raise

    def _mission(self) -> None:
        while not self.mission_done:
            self._pump(0.05)

    def _end_action(self) -> None:
        s = self.cfg.session
        self._ending = True  # a mode change away from OFFBOARD is ours now
        self.session.set_hold()
        self.streaming = False
        if s.end_action == "land":
            self.session.set_land()
            if not self.session.wait_until(
                lambda: self.session.vehicle.heartbeat is not None and not self.session.vehicle.heartbeat.armed,
                s.land_timeout_s,
            ):
                raise SessionError(ExitCode.FAILURE, f"landing: the vehicle did not disarm within {s.land_timeout_s:g} s")

    def _safe_stop(self, why: str, keep_streaming_until_hold: bool) -> str:
        """Hold and stop streaming; errors here are logged, never raised (we are already ending).
        Returns what was done, for the exit message."""
        self._ending = True
        if not keep_streaming_until_hold:
            self.streaming = False
        self._statustext(MAV_SEVERITY_CRITICAL if not keep_streaming_until_hold else MAV_SEVERITY_INFO, why)
        hb = self.session.vehicle.heartbeat
        done = "streaming stopped"
        try:
            if hb is not None and self.link.can_send:
                if not keep_streaming_until_hold and self.profile == "ardupilot" and self._offboard_commanded:
                    self._level_now()  # ArduPilot keeps flying our last body rates until GUID_TIMEOUT otherwise
                if hb.armed or hb.offboard:
                    self.session.set_hold()
                    done = "switched to hold, streaming stopped"
                if self._armed_by_us and self.mission_t0_ms is None:
                    self.session.disarm()  # never flew: leave it disarmed, as we found it
                    done += ", disarmed"
            else:
                done = "vehicle never heard: nothing to hold, streaming stopped"
        except SessionError as exc:
            log.error("safe stop: %s", exc)
            done = f"hold NOT confirmed ({exc}), streaming stopped"
        self.streaming = False
        return done

    def _level_now(self) -> None:
        """Level-attitude setpoints at the plane's heading with the hover thrust (ArduPilot aborts; three, since
        a datagram may be lost)."""
        try:
            for _ in range(3):
                self.link.send_level_setpoint(self.latest_ms or 0, self.cfg.plane.heading_rad,
                                              self.thrust.normalised(self.model.hover_thrust_n)[0])
            log.warning("abort: level attitude sent (ArduPilot would keep the last body rates for GUID_TIMEOUT)")
        except (OSError, ValueError) as exc:
            log.error("abort: level setpoint not sent: %s", exc)

    def _statustext(self, severity: int, text: str) -> None:
        log.log(logging.ERROR if severity <= MAV_SEVERITY_CRITICAL else logging.INFO, "STATUSTEXT: companion: %s", text)
        try:
            self.link.statustext(severity, f"companion: {text}")
        except Exception as exc:  # the link may be gone
            log.debug("statustext not sent: %s", exc)

    # ------------------------------------------------------------------------------------ run
    def run(self) -> FlightResult:
        try:
            self.link.open()
        except OSError as exc:
            msg = f"cannot open {self.link.config.connect}: {exc}"
            log.error(msg)
            return FlightResult(ExitCode.PROCESS, msg, {})
        code, message = ExitCode.OK, "mission complete"
        try:
            try:
                self._startup()
                self._arm_and_switch()
                self._mission()
                self._end_action()
                message = f"mission complete; end action {self.cfg.session.end_action} confirmed"
            except StopRequested:
                done = self._safe_stop("stop requested: hold", keep_streaming_until_hold=True)
                message = f"stop requested (SIGINT/SIGTERM): {done}"
            except FlightAbort as exc:
                code, message = exc.code, f"watchdog: {exc.reason}"
                self._safe_stop(f"abort: {exc.reason}"[:200], keep_streaming_until_hold=False)
            except SessionError as exc:
                code, message = exc.code, str(exc)
                if exc.code in (ExitCode.REFUSED, ExitCode.TELEMETRY, ExitCode.FAILURE):
                    self._safe_stop(message[:200], keep_streaming_until_hold=False)
                self.streaming = False
            except Exception as exc:  # a bug must still end the session safely
                log.exception("internal error")
                code, message = ExitCode.FAILURE, f"internal error: {exc!r}"
                self._safe_stop(f"abort: internal error {type(exc).__name__}", keep_streaming_until_hold=False)
        finally:
            summary = self._summary(code, message)
            try:
                self.out_dir.mkdir(parents=True, exist_ok=True)
                self.steplog.write_csv(self.out_dir / "steps.csv")
                write_summary(self.out_dir / "summary.json", summary)
            finally:
                self.link.close()
        self.exit_reason = message
        (log.info if code == ExitCode.OK else log.error)("%s (exit %d %s)", message, int(code), code.name)
        return FlightResult(code, message, summary)

    # ------------------------------------------------------------------------------------ summary
    def _summary(self, code: ExitCode, message: str) -> dict:
        sl = self.steplog
        ids = sl.obstacle_ids
        dur = self.scenario.duration_s
        t = sl.column("t_s")
        sel = t <= dur + 1e-9
        ex, ey = sl.column("est_x_m")[sel], sl.column("est_y_m")[sel]
        rx, ry = sl.column("ref_x_m")[sel], sl.column("ref_y_m")[sel]
        err = (ex - rx) ** 2 + (ey - ry) ** 2
        err = err**0.5
        F, M = sl.column("thrust_n")[sel], sl.column("moment_nm")[sel]
        status = [r[sl.columns.index("qp_status")] for r, s in zip(sl.rows, sel) if s]
        fallback = sl.column("fallback")[sel]
        clear = {i: sl.column(f"clearance_est_{i}_m")[sel] for i in ids}
        hmin = {i: float(sl.column(f"h_{i}")[sel].min()) for i in ids if sel.any()}
        gmin = {i: float(sl.column(f"g_hat_{i}")[sel].min()) for i in ids if sel.any()}
        cmin_by = {i: float(v.min()) for i, v in clear.items() if v.size}
        cmin = min(cmin_by.values()) if cmin_by else None
        n = int(sel.sum())
        is_sp = getattr(self.reference, "is_setpoint", False)
        ekf_c = self.ekf.counters
        return {
            "scenario": self.scenario.name,
            "cbf": self.cbf_enabled,
            "steps": n,
            "min_clearance_m": cmin,
            "clearance_source": "estimate",
            "collided": bool(cmin is not None and cmin < 0.0),
            "infeasible_steps": int(sum(s == StepStatus.INFEASIBLE.value for s in status)),
            "unverified_steps": int(sum(s == StepStatus.UNVERIFIED.value for s in status)),
            "fallback_steps": int(fallback.sum()) if n else 0,
            "max_cbf_residual": float(sl.column("max_cbf_residual")[sel].max()) if n else 0.0,
            "final_error_m": float(err[-1]) if n else None,
            "settle_time_s": (settle_time_s(t[sel], err, SETTLE_RADIUS_M) if (is_sp and n) else None),
            "min_thrust_n": float(F.min()) if n else None,
            "max_thrust_n": float(F.max()) if n else None,
            "max_abs_moment_nm": float(abs(M).max()) if n else None,
            "step_time_us_median": percentile(self.ctrl_us, 0.5),
            "step_time_us_p99": percentile(self.ctrl_us, 0.99),
            "min_clearance_by_obstacle_m": cmin_by,
            "min_h_by_obstacle": hmin,
            "min_g_hat_by_obstacle": gmin,
            "limits": {"max_thrust_n": self.model.max_thrust_n, "max_moment_nm": self.model.max_moment_nm},
            "exit_code": int(code),
            "exit_reason": message,
            "mission_start_time_boot_ms": self.mission_t0_ms,
            "took_over_armed_vehicle": self.took_over,
            "end_action": self.cfg.session.end_action,
            "park_point": None if self.park is None else
            {"x_m": self.park.x_m, "y_m": self.park.y_m, "clearance_m": self.park.clearance_m},
            "min_clearance_after_mission_m": (
                min(float(sl.column(f"clearance_est_{i}_m")[~sel].min()) for i in ids) if ids and (~sel).any() else None
            ),
            "autopilot_profile": self.profile,
            "latency_compensation": {
                "enabled": self.rtt is not None,
                "round_trip_s_median": self.rtt.round_trip_s if self.rtt else None,
                "round_trip_samples": self.rtt.samples if self.rtt else 0,
                "round_trip_rejected": self.rtt.rejected if self.rtt else 0,
                "max_compensated_periods": self.comp_periods_max,
                "timesync_sent": self.timesync_sent,
            },
            "autopilot_params": dict(self.autopilot_params),
            "max_abs_lateral_m": self.max_abs_lateral_m,
            "max_abs_roll_rad": self.max_abs_roll_rad,
            "thrust_map": {
                "scale_n_initial": self.hover.cfg.initial_scale_n if self.hover else self.thrust.scale_n,
                "scale_n_final": self.thrust.scale_n,
                "hover_thrust_initial": self.initial_hover_thrust,
                "hover_thrust_final": self._hover_thrust_of(self.thrust.scale_n),
                "curve_factor": self.thrust.curve_factor,
                "autopilot_params": dict(self.thrust_params),
                "estimated": self.hover is not None,
                "estimator_updates": self.hover.updates if self.hover else 0,
                "estimator_gated": self.hover.gated if self.hover else 0,
                "estimator_sigma_fraction": self.hover.sigma_fraction if self.hover else None,
            },
            "duration_s": float(t[sel][-1]) if n else 0.0,
            "control_rate_hz": self.cfg.rate_hz,
            "setpoints_sent": self.setpoints_sent,
            "latency_us_median": percentile(self.latencies_us, 0.5),
            "latency_us_p99": percentile(self.latencies_us, 0.99),
            "latency_us_max": max(self.latencies_us) if self.latencies_us else None,
            "latency_clock": "ATTITUDE datagram's kernel receive timestamp (SO_TIMESTAMPNS) -> setpoint sendto returned",
            "handler_latency_us_median": percentile(self.handler_latencies_us, 0.5),
            "handler_latency_us_p99": percentile(self.handler_latencies_us, 0.99),
            "ekf_step_us_median": percentile(self.ekf_us, 0.5),
            "ekf_step_us_p99": percentile(self.ekf_us, 0.99),
            "late_steps": self.late_steps,
            "skipped_stale_periods": self.skipped_stale,
            "late_step_threshold_us": self.cfg.watchdog.late_step_fraction * self.cfg.period_s * 1e6,
            "thrust_clipped_steps": self.thrust_clips,
            "link": self.link.counters.as_dict(),
            "estimator": {
                "gated_outliers": ekf_c.gated_position + ekf_c.gated_attitude,
                **ekf_c.as_dict(),
            },
            "obstacle_tracks": {
                str(k): {"samples": tr.samples, "gated": tr.gated, "reacquired": tr.reacquired,
                         "out_of_order": tr.out_of_order, "duplicates": tr.duplicates}
                for k, tr in self.trackers.items()
            },
            "rejected": self.link.counters.rejected_source + self.link.counters.rejected_invalid
            + self.link.counters.bad_frames,
            "gated_outliers": ekf_c.gated_position + ekf_c.gated_attitude,
        }
