"""The companion's flight: session hand-shake, the control loop, watchdogs, the end action, the logs.

One thread. The link is pumped (select on its fd with a timeout, then read and dispatch what is there,
within a reading budget) by every wait, so the loop answers the newest ATTITUDE of each poll with one
SET_ATTITUDE_TARGET from the first telemetry on, also while the session waits for an ACK or a HEARTBEAT
(docs/interfaces.md, "Answering"). When the loop keeps up (always in lockstep) that is every ATTITUDE.

The runner is split by concern: this module wires the parts and holds the link's handlers;
companion/runtime/lifecycle.py the stages (start-up, hand-shake, mission, end); companion/runtime/loop.py the
per-period work (fusion, the answer, the control step); companion/runtime/actuation.py the rate-loop
inverse and thrust map; companion/runtime/watchdogs.py the wall-clock watchdogs on an injected clock;
companion/runtime/summary.py the summary; companion/runtime/realtime.py the real-time scheduling option.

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
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from companion.config.companion import CompanionConfig
from companion.config.scenario import Scenario
from companion.control.barrier import ObstacleState
from companion.control.controller import SequentialController
from companion.control.park import Disk, LineRef, ParkPoint, park_point
from companion.control.reference import SetpointRef, reference_from_scenario
from companion.estimation.delay import InputSchedule, RoundTripEstimator
from companion.estimation.ekf import EkfConfig, PlanarEKF
from companion.estimation.hover import HoverEstimatorConfig, HoverThrustEstimator
from companion.estimation.margin import ARDUPILOT_SCALE_PARAMS, AccuracyMargin, ArduPilotInnovationScale, MarginConfig
from companion.estimation.tracker import ObstacleTracker, TrackerConfig
from companion.exit_codes import ExitCode
from companion.mavlink.link import Link, LinkConfig
from companion.mavlink.transport import DatagramTransport
from companion.mavlink.session import OffboardSession
from companion.mavlink.telemetry import AttitudeSample, PositionSample, VehicleHeartbeat
from companion.model.params import ModelParams
from companion.runtime.actuation import Actuator
from companion.runtime.lifecycle import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, Lifecycle  # noqa: F401
from companion.runtime.loop import (  # noqa: F401
    HELD_RESTART_FALLBACK_MS, PRE_MISSION_PUMP_CAP_S, FlightAbort, PeriodLoop, StopRequested,
)
from companion.runtime.realtime import RealtimeRequest, apply_realtime
from companion.runtime.setpoint import ThrustMapper
from companion.runtime.steplog import StepLog, write_summary
from companion.runtime.summary import SETTLE_RADIUS_M, flight_summary  # noqa: F401
from companion.runtime.watchdogs import StreamStats, Watchdogs

log = logging.getLogger(__name__)
# While the held restart is awaited, a TIMESYNC goes beside a setpoint at most this often in vehicle time (see
# FlightRunner._maybe_timesync)
AWAITED_TIMESYNC_SPACING_MS = 20

PARK_SPEED_M_S = 1.0  # the park end action's reference speed to the park point
READ_BUDGET_FRACTION = 0.25  # of the control period: the most one poll spends reading before the loop answers
TLOG_NAME = "companion.tlog"  # in --out: every frame of the link, both directions (companion/mavlink/tlog.py)
_MAV_CMD_DO_SET_MODE = 176
_MAV_RESULT_ACCEPTED = 0
_StreamStats = StreamStats  # the name before the split


_WARM_IMPORTS: list[threading.Thread] = []


def warm_estimator_imports() -> None:
    """Import the estimator's library (filterpy, which imports scipy.stats: about a second at rest, several
    under load) in a thread, while the main thread already reads the link and waits for the vehicle; the
    estimator is built when the vehicle is heard (``_build_estimator`` joins this thread first)."""
    if _WARM_IMPORTS or "filterpy.kalman" in sys.modules:
        return

    def _import() -> None:
        try:
            import filterpy.kalman  # noqa: F401
        except Exception as exc:  # reported again, with its traceback, when the estimator is built
            log.debug("estimator import failed in the background: %r", exc)

    t = threading.Thread(target=_import, name="estimator-import", daemon=True)
    _WARM_IMPORTS.append(t)
    t.start()


@dataclass
class FlightResult:
    code: ExitCode
    message: str
    summary: dict


class FlightRunner(Lifecycle, PeriodLoop):
    """Flies ``scenario`` over the link described by ``config`` with ``controller``.

    ``stop_requested`` is polled from the loop (the CLI sets it from SIGINT / SIGTERM). ``defer_estimator``:
    build the estimator (filterpy, scipy) only after the link is open and the wait for the vehicle announced,
    so that start-up shows a sign of life at once (``companion fly``); tests build it at once.
    """

    # Long (about 70 lines): 13 keyword options and the attributes the loop and its parts read, set in one place;
    # the construction steps are already helpers (_make_link, _make_trackers, _make_actuation, _init_loop_state).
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
        realtime: RealtimeRequest | None = None,
        defer_estimator: bool = False,
        tlog: bool = False,
        transport: DatagramTransport | None = None,
    ) -> None:
        self.scenario = scenario
        self.cfg = config
        self.ctrl = controller
        self.model = model
        self.out_dir = Path(out_dir)
        self.cbf_enabled = cbf_enabled
        self.stop_requested = stop_requested
        self.clock = wall_clock
        self.realtime = realtime
        self.realtime_status: dict | None = None
        self.stage_times_s: dict[str, float | None] = {}
        self.tlog_path = self.out_dir / TLOG_NAME if tlog else None
        self.reference = reference_from_scenario(scenario.reference)
        self._period_ms = int(round(1000.0 * config.period_s))
        self.link = self._make_link(config, connect, transport)
        self.session = OffboardSession(
            self.link, self._pump, wall_clock, config.session.command_timeout_s, config.session.command_attempts,
            ardupilot_guided_mode=config.autopilot.ardupilot_guided_mode,
            ardupilot_hold_mode=config.autopilot.ardupilot_hold_mode,
            retry_rejected_s=config.session.retry_rejected_s,
        )
        self.profile: str | None = None
        self.autopilot_params: dict[str, float] = {}
        self.thrust_params: dict[str, float] = {}  # the autopilot's thrust parameters as read (check_thrust_params)
        self.ekf: PlanarEKF | None = None
        if not defer_estimator:
            self._build_estimator()
        self._make_trackers(scenario, config)
        self._make_actuation(config, model)
        lc = config.latency
        self.rtt = (RoundTripEstimator(config.period_s, lc.max_delay_s, lc.window, lc.autopilot_delay_s)
                    if lc.enabled else None)
        self.inputs = InputSchedule((model.hover_thrust_n, 0.0), lc.max_delay_s + 4.0 * config.period_s,
                                    self.thrust.normalised(model.hover_thrust_n)[0])
        self._timesync_period_s = 1.0 / lc.timesync_rate_hz
        self._next_timesync_s = 0.0
        self._timesync_out: dict[int, int] = {}
        self._timesync_last_ts1: int | None = None  # the newest request, until answered
        self._timesync_last_ms = -(10**9)  # vehicle time of the newest request
        self.steplog = StepLog([o.id for o in scenario.obstacles])
        self._static_states = [
            ObstacleState(o.id, (float(o.center_m[0]), float(o.center_m[1])), radius_m=float(o.radius_m))
            if o.kind == "static" and o.center_m is not None else None
            for o in scenario.obstacles
        ]
        # px4: every barrier widened by k sigma of the autopilot's reported position accuracy (ESTIMATOR_STATUS)
        self.margin = AccuracyMargin(MarginConfig(sigma_factor=config.estimator.accuracy_margin_sigma))
        self.ardupilot_scale = ArduPilotInnovationScale()  # EK3_* read at start-up when the margin is on
        self.ekf_status_reports = 0
        self.watchdogs = Watchdogs(config.watchdog, wall_clock, config.period_s)
        self._init_loop_state(scenario, config)
        self._init_metrics()
        self.link.hold_after_last_attitude = True  # until the mission starts (see PeriodLoop._pump)

    # ------------------------------------------------------------------------------------ construction
    def _make_link(self, config: CompanionConfig, connect: str | None,
                   transport: DatagramTransport | None = None) -> Link:
        return Link(
            LinkConfig(
                connect=transport.describe if transport is not None else (connect or config.link.connect),
                source_system=config.link.source_system,
                source_component=config.link.source_component,
                target_system=config.link.target_system,
                target_component=config.link.target_component,
                obstacle_sysids=tuple(int(o.mavlink_sysid) for o in self.scenario.moving_obstacles),  # type: ignore[arg-type]
                heartbeat_rate_hz=config.link.heartbeat_rate_hz,
                spin_s=config.link.spin_s,
                signing_key=config.link.signing_key,
                signing_link_id=config.link.signing_link_id,
                require_signing=config.link.require_signing,
                plane_heading_rad=config.plane.heading_rad,
                plane_offset_m=config.plane.offset_m,
                read_budget_s=READ_BUDGET_FRACTION * config.period_s,
                tlog_path=None if self.tlog_path is None else str(self.tlog_path),
            ),
            self,
            self.clock,
            transport,
        )

    @staticmethod
    def _estimator_imported() -> bool:
        return not (_WARM_IMPORTS and _WARM_IMPORTS[-1].is_alive())

    def _build_estimator(self) -> None:
        if _WARM_IMPORTS:
            _WARM_IMPORTS[-1].join()
        e, model = self.cfg.estimator, self.model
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
                max_predict_step_s=self.cfg.period_s,
                max_position_lag_s=e.max_position_lag_s,  # px4: asynchronous position samples
            )
        )
        self.ekf.set_held(e.held_before_mission)

    def _make_trackers(self, scenario: Scenario, config: CompanionConfig) -> None:
        t = config.tracker
        tcfg = TrackerConfig(
            position_sigma_m=t.position_sigma_m,
            velocity_sigma_m_s=t.velocity_sigma_m_s,
            jerk_noise_m_s3=t.jerk_noise_m_s3,
            stale_after_s=t.stale_after_s,
            gate_chi2=t.gate_chi2,
            reacquire_after_gated=t.reacquire_after_gated,
        )
        moving = scenario.moving_obstacles
        self.trackers = {int(o.mavlink_sysid): ObstacleTracker(int(o.mavlink_sysid), tcfg) for o in moving}  # type: ignore[arg-type]
        # where each moving obstacle was seen (vehicle time, every 0.1 s): the park end action avoids all of it
        self._seen: dict[int, list[tuple[float, float]]] = {int(o.mavlink_sysid): [] for o in moving}  # type: ignore[arg-type]
        self._seen_next_s: dict[int, float] = {}

    def _make_actuation(self, config: CompanionConfig, model: ModelParams) -> None:
        tm, he, e = config.thrust_map, config.hover_estimator, config.estimator
        thrust = ThrustMapper(tm.scale_n(model.mass_kg, model.gravity_m_s2), tm.curve_factor)
        self.hover = HoverThrustEstimator(HoverEstimatorConfig(
            mass_kg=model.mass_kg, gravity_m_s2=model.gravity_m_s2, curve_factor=tm.curve_factor,
            initial_scale_n=thrust.scale_n, initial_sigma_fraction=he.initial_sigma_fraction,
            process_noise_fraction_per_sqrt_s=he.process_noise_fraction_per_sqrt_s,
            velocity_sigma_m_s=e.velocity_sigma_m_s, accel_noise_m_s2=he.accel_noise_m_s2, window_s=he.window_s,
            gate_chi2=he.gate_chi2,
            motor_tau_s=he.motor_tau_s,  # px4: the thrust flown lags the command (SIH_T_TAU)
            drag_n_per_m_s=he.drag_n_per_m_s,  # px4 SIH: SIH_KDV, linear drag
        )) if tm.estimate_hover else None
        o = config.out_of_plane
        oop = dataclasses.replace(o.gains, gravity_m_s2=model.gravity_m_s2) if o.enabled else None
        step = math.inf if config.max_rate_step_rad_s is None else config.max_rate_step_rad_s
        self.actuator = Actuator(model.inertia_kg_m2, config.tau_s, config.period_s, model.max_moment_nm, thrust,
                                 self.hover, oop, model.mass_kg, model.gravity_m_s2, step)
        self.initial_hover_thrust = self.actuator.hover_thrust_of(thrust.scale_n)

    def _init_loop_state(self, scenario: Scenario, config: CompanionConfig) -> None:
        self.streaming = True
        self.abort: tuple[ExitCode, str] | None = None
        self._ending = False
        self._in_poll = False
        self._pending_answer: tuple[AttitudeSample, int, bool] | None = None
        self._poll_positions: list[PositionSample] = []
        self._pending_pos: PositionSample | None = None
        self._last_pos: PositionSample | None = None
        self._last_answered_ms: int | None = None
        self.first_setpoint_ms: int | None = None
        self.latest_ms: int | None = None
        self._offboard_commanded = False
        self._offboard_seen = False
        self._offboard_heartbeat_seen = False  # a HEARTBEAT (not only the ACK) has shown OFFBOARD
        self._unconfirmed_other_mode_heartbeats = 0  # in the mission, before that HEARTBEAT: see on_heartbeat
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
        self._consecutive_infeasible = 0
        self._brake = None  # giving up: braking with the barrier on before the hold (PeriodLoop._give_up)
        self._last_total_thrust_n: float | None = None  # the last setpoint's thrust (thrust-dependent M bound)
        self._armed_by_us = False
        self.took_over = False  # the vehicle was already armed when this session first heard it
        self.held_restart_ms: int | None = None  # when the held estimate restarted (see HELD_RESTART_FALLBACK_MS)
        self._in_step_reply = False  # a TIMESYNC reply with a round trip of 0 came (pre-mission)
        self._restart_closed = False  # the stream before OFFBOARD is over: no held restart any more
        # The estimators' clock: vehicle seconds from this time_boot_ms (the held restart's, else 0), so that
        # their arithmetic on times does not depend on how long the vehicle ran before the stream began.
        self.estimator_origin_ms = 0
        self._attitudes_this_poll = 0

    def _init_metrics(self) -> None:
        self.max_abs_lateral_m = 0.0
        self.max_abs_roll_rad = 0.0
        self.comp_periods_max = 0
        self.timesync_sent = 0
        self.skipped_stale = 0  # ATTITUDE periods read but not answered (a newer one was in the same poll)
        self.skipped_samples = 0  # vehicle samples read but not fused (a newer one of the same kind was there)
        self.catch_ups = 0  # gaps the estimator predicted over in one step
        self._gated_runs = [0, 0]  # position, attitude updates refused by the gate in a row (loop._maybe_reacquire)
        self._last_accepted_ms: list[int | None] = [None, None]  # position, attitude: the last update accepted
        self.reacquire_refused = 0  # reacquisitions refused: a jump the vehicle could not have flown
        self._caught_up = False  # a catch-up in the poll being handled
        self.backlog_drains = 0  # polls that read on through a backlog (loop._drain_if_behind)
        self._last_att: AttitudeSample | None = None  # the newest ATTITUDE fused (reacquisition)
        self._ekf_ns = 0
        self._handler_ns = 0
        self.latencies_us: list[float] = []  # kernel receive timestamp of the ATTITUDE -> sendto returned
        self.handler_latencies_us: list[float] = []  # start of the ATTITUDE's handling -> sendto returned
        self.ctrl_us: list[float] = []
        self.ekf_us: list[float] = []
        self.late_steps = 0
        self.thrust_clips = 0
        self.setpoints_sent = 0
        self.max_setpoint_gap_ms = 0.0  # wall clock, mission only
        self.max_setpoint_gap_at_ms: int | None = None  # time_boot_ms of the setpoint that ended it
        self._last_setpoint_wall_s: float | None = None
        self.exit_reason = ""

    # ------------------------------------------------------------------------------------ views
    @property
    def thrust(self) -> ThrustMapper:
        return self.actuator.thrust

    @property
    def rate_inverse(self):
        return self.actuator.rate_inverse

    @property
    def att_stats(self) -> StreamStats:
        return self.watchdogs.attitude

    @property
    def pos_stats(self) -> StreamStats:
        return self.watchdogs.position

    @property
    def _streams_established(self) -> bool:
        return self.watchdogs.armed

    @_streams_established.setter
    def _streams_established(self, value: bool) -> None:
        self.watchdogs.armed = bool(value)

    def _hover_thrust_of(self, scale_n: float) -> float:
        return self.actuator.hover_thrust_of(scale_n)

    # ------------------------------------------------------------------------------------ link handler
    def on_heartbeat(self, hb: VehicleHeartbeat, wall_s: float) -> None:
        self.session.on_heartbeat(hb, wall_s)
        if self._offboard_commanded and not self._ending:
            # the latest HEARTBEAT decides: a flag once set is cleared by one that shows another mode
            if hb.offboard:
                self._offboard_seen = True
                self._offboard_heartbeat_seen = True
            elif self._offboard_seen and self.mission_t0_ms is None and self.abort is None:
                self._offboard_seen = False
                self._set_abort(ExitCode.WATCHDOG, f"vehicle left OFFBOARD before mission start (now {hb.mode_name()})")
        if self.mission_t0_ms is not None and not self._ending and not hb.offboard and self.abort is None:
            if not self._offboard_heartbeat_seen and self._unconfirmed_other_mode_heartbeats == 0:
                # A mission started on the switch's COMMAND_ACK, before any HEARTBEAT showed OFFBOARD. PX4 can send
                # one HEARTBEAT composed before its mode changed after that ACK (SIH, session 6: ACK ACCEPTED, then
                # 13 ms later a HEARTBEAT still in AUTO.LOITER): that one is not the vehicle leaving OFFBOARD. The
                # next HEARTBEAT decides; meanwhile the vehicle holds in its own mode if it did refuse.
                self._unconfirmed_other_mode_heartbeats = 1
                log.warning("a HEARTBEAT in %s right after the OFFBOARD switch was acknowledged: taken as sent "
                            "before the switch; the next HEARTBEAT decides", hb.mode_name())
            else:
                self._set_abort(ExitCode.WATCHDOG, f"vehicle left OFFBOARD during the mission (now {hb.mode_name()})")

    def on_command_ack(self, command: int, result: int) -> None:
        self.session.on_command_ack(command, result)
        # The vehicle acknowledges the OFFBOARD switch at the moment it changes mode, beside the HEARTBEAT that
        # shows it. Either one starts the mission, so that one lost datagram cannot leave the vehicle flying
        # the neutral pre-mission setpoint in OFFBOARD; the session still confirms the mode from a HEARTBEAT,
        # and a later HEARTBEAT in another mode clears it again (on_heartbeat).
        if command == _MAV_CMD_DO_SET_MODE and result == _MAV_RESULT_ACCEPTED and self._offboard_commanded \
                and not self._ending:
            self._offboard_seen = True

    def on_estimator_status(self, pos_horiz_accuracy_m: float, pos_vert_accuracy_m: float) -> None:
        self.margin.report(pos_horiz_accuracy_m, pos_vert_accuracy_m)  # px4: the measurement-robust margin

    def on_ekf_status_report(self, pos_horiz_ratio: float, pos_vert_ratio: float, flags: int) -> None:
        """ArduPilot: its EKF3's normalised innovation test ratios, in metres through ardupilot_scale (margin.py)."""
        if self.profile != "ardupilot":
            return
        self.ekf_status_reports += 1
        sc = self.ardupilot_scale
        self.margin.report(sc.horizontal_m(pos_horiz_ratio), sc.vertical_m(pos_vert_ratio))

    def on_statustext(self, severity: int, text: str) -> None:
        self.session.on_statustext(severity, text)

    def on_timesync(self, tc1_ns: int, ts1_ns: int) -> None:
        """An answer to one of our TIMESYNC requests: ts1 = the vehicle time T we sent it beside, tc1 = the
        vehicle's clock when it arrived: the round trip in vehicle time."""
        if ts1_ns == self._timesync_last_ts1:
            self._timesync_last_ts1 = None  # answered: the next one may go (see _maybe_timesync)
        if self.rtt is not None and self._timesync_out.pop(ts1_ns, None) is not None:
            self.rtt.add((tc1_ns - ts1_ns) / 1e9)
            if tc1_ns == ts1_ns and self.mission_t0_ms is None:
                self._in_step_reply = True  # the vehicle handled our request in its own period: see _fuse_attitude

    def _restart_awaited(self) -> bool:
        """Before the mission, while the held estimate waits for its restart (HELD_RESTART_FALLBACK_MS)."""
        return self.mission_t0_ms is None and self.held_restart_ms is None and not self._restart_closed \
            and self.ekf is not None and self.ekf.held

    def _maybe_timesync(self, t_ms: int) -> None:
        """A TIMESYNC request every 1/timesync_rate_hz (wall), ts1 = t_ms in ns of the vehicle clock. While the
        held restart is awaited, also beside the first setpoint after the last request was answered: the restart
        must not depend on where the wall clock puts the requests in vehicle time. A lockstep vehicle runs 10-30
        times real time in one process, so 1/rate of wall time can be more than the whole window the restart has
        (about 3 s of vehicle time), and the run then flew without it (docs/defects-19.md, session 5). In
        lockstep the answer comes within the period, so a request goes beside every setpoint until the restart;
        a real-time vehicle gets one per round trip for those few seconds before OFFBOARD, at most one per
        AWAITED_TIMESYNC_SPACING_MS of vehicle time (50 Hz: PX4 and ArduPilot never reply with a round trip of 0,
        so for them the restart never comes and this bounds what they get; spaced in vehicle time, so a lockstep
        run still does not depend on the wall clock)."""
        if self.rtt is None:
            return
        now = self.clock()
        if now < self._next_timesync_s and not (self._timesync_last_ts1 is None and self._restart_awaited()
                                                and t_ms - self._timesync_last_ms >= AWAITED_TIMESYNC_SPACING_MS):
            return
        self._next_timesync_s = now + self._timesync_period_s
        self._timesync_last_ms = t_ms
        ts1 = t_ms * 1_000_000
        self._timesync_last_ts1 = ts1
        if len(self._timesync_out) > 64:
            self._timesync_out.clear()  # answers that never came
        self._timesync_out[ts1] = t_ms
        self.link.timesync_request(ts1)
        self.timesync_sent += 1

    def on_param_value(self, name: str, value: float, param_type: int) -> None:
        self.session.on_param_value(name, value, param_type)

    def on_obstacle(self, sysid: int, sample: PositionSample, wall_s: float) -> None:
        tr = self.trackers.get(sysid)
        if tr is not None:
            t_s = self._vt(sample.time_boot_ms)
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

    # ------------------------------------------------------------------------------------ run
    def run(self) -> FlightResult:
        try:
            self.link.open()
        except OSError as exc:
            msg = f"cannot open {self.link.config.connect}: {exc}"
            log.error(msg)
            return FlightResult(ExitCode.PROCESS, msg, {})
        lc = self.link.config
        self._stage("link open", f"waiting for HEARTBEAT from {lc.target_system}/{lc.target_component} on "
                    f"{lc.connect} …")
        if self.ekf is None:
            warm_estimator_imports()  # before the real-time switch: the import thread stays at normal priority
        if self.realtime is not None:
            self.realtime_status = apply_realtime(self.realtime)  # this (the loop's) thread
        code, message = ExitCode.FAILURE, "internal error: interrupted"
        try:
            code, message = self._fly()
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

    def _summary(self, code: ExitCode, message: str) -> dict:
        return flight_summary(self, code, message)
