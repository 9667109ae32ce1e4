"""The flight's lifecycle: start-up → hand-shake → mission → end action (or a safe stop).

Each stage is announced on one log line as it begins or ends (``_stage``), with the time since the process
started, so that a user sees at once where a start-up waits: the link open and ``waiting for HEARTBEAT``,
the vehicle heard, parameters read, telemetry rates verified, armed and in OFFBOARD, mission start.

The mission starts only while the latest HEARTBEAT shows OFFBOARD (GUIDED on ArduPilot): a HEARTBEAT that
shows another mode after the switch was confirmed, before the mission's first step, clears the flag and
ends the session (watchdog), so a vehicle that failsafed into a land mode is never "started".
"""

from __future__ import annotations

import gc
import logging
import math

from companion.control.controller import StartupError
from companion.estimation.margin import ArduPilotInnovationScale
from companion.estimation.tracker import StaleTrackError
from companion.exit_codes import ExitCode
from companion.mavlink.link import MSG_ID_ATTITUDE, MSG_ID_EKF_STATUS_REPORT, MSG_ID_LOCAL_POSITION_NED
from companion.mavlink.session import SessionError, check_thrust_params
from companion.mavlink.telemetry import VehicleHeartbeat
from companion.runtime.loop import HELD_RESTART_FALLBACK_MS, FlightAbort, StopRequested
from companion.runtime.realtime import process_age_s

log = logging.getLogger(__name__)

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_INFO = 6
MAV_PARAM_TYPE_REAL32 = 9
AT_REST_M_S = 0.3  # in-plane speed below which a braking ArduPilot is handed to its hold mode
BACKLOG_DRAIN_S = 1.0  # at most this long to read what waited in the socket before the rate check


class Lifecycle:
    """Mixin of :class:`companion.runtime.flight.FlightRunner`: the stages of a session."""

    def _stage(self, name: str, detail: str = "") -> None:
        age = process_age_s()
        self.stage_times_s[name] = age
        log.info("%s%s%s", name, f": {detail}" if detail else "", "" if age is None else f" ({age:.2f} s since launch)")

    # ------------------------------------------------------------------------------------ start-up
    def _startup(self) -> None:
        s = self.cfg.session
        lc = self.cfg.link
        # What is allocated so far (configuration, controller, estimator, modules) is long-lived: keep it out of
        # the collector's way for the flight. Done before the vehicle is heard: once we stream, a full collection
        # (~50 ms of CPU, several times that on a loaded machine) would hold a lockstep vehicle past its
        # lockstep timeout, and the run would no longer be a function of vehicle time alone.
        gc.collect()
        gc.freeze()
        hb = self.session.wait_heartbeat(s.heartbeat_timeout_s)
        if self.ekf is None:
            # its imports were started beside the wait (warm_estimator_imports): let them finish while the link
            # is read (heartbeats, acks), then build it
            self.session.wait_until(self._estimator_imported, s.heartbeat_timeout_s + 600.0, 0.05)
            self._build_estimator()
            # the estimator's (and its imports') objects are long-lived too: collected and frozen here, still
            # before the first setpoint (nothing is answered without the estimator), so never while we stream
            gc.collect()
            gc.freeze()
        self._stage("heartbeat", f"vehicle {lc.target_system}/{lc.target_component} heard: {hb.mode_name()}, "
                    f"{'armed' if hb.armed else 'disarmed'}")
        self.profile = self.session.select_profile(self.cfg.autopilot.profile, hb)
        log.info("autopilot profile: %s (configured %s)", self.profile, self.cfg.autopilot.profile)
        self._check_autopilot_params()
        self._stage("parameters", ", ".join(f"{k} = {v:g}" for k, v in self.autopilot_params.items()) or "none needed")
        if hb.armed:
            self._take_over(hb)
        self._request_and_check_rates()
        self._stage("rates", f"ATTITUDE {self.att_stats.rate_hz():.1f} Hz, LOCAL_POSITION_NED "
                    f"{self.pos_stats.rate_hz():.1f} Hz (vehicle clock)")
        self._wait_obstacles_and_stream()
        # the controller must be able to start from here (ĝ(0) ≥ 0, ĥ(0) > 0 per obstacle)
        try:
            self.ctrl.check_start(0.0, self.ekf.x, self._obstacle_states(0.0, self._vt(self.latest_ms or 0)))
        except (StartupError, StaleTrackError) as exc:
            raise SessionError(ExitCode.FAILURE, f"cannot start from the estimated state: {exc}") from None
        self.ctrl.reset()

    def _request_and_check_rates(self) -> None:
        """Ask for both streams at the control rate; wait for them; measure their rates on the vehicle clock."""
        s = self.cfg.session
        for name, mid in (("ATTITUDE", MSG_ID_ATTITUDE), ("LOCAL_POSITION_NED", MSG_ID_LOCAL_POSITION_NED)):
            res = self.session.set_message_interval(mid, self.cfg.rate_hz)
            if res != 0:
                log.warning("SET_MESSAGE_INTERVAL %s at %g Hz: %s (the received rate decides)", name,
                            self.cfg.rate_hz, "no ACK" if res is None else f"result {res}")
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
        # What waited in the socket from before the rate request (read over several polls, within their
        # budget) is not the requested stream: measure from when the backlog is read, and over each stream's
        # own samples from its first one after that (a jump in vehicle time, samples the kernel dropped from a
        # full socket buffer, does not end the window early).
        self.session.wait_until(lambda: not getattr(self.link, "backlog", False), BACKLOG_DRAIN_S)
        self.att_stats.open_window()
        self.pos_stats.open_window()
        need_ms = s.rate_check_s * 1000.0

        def measured() -> bool:
            return all(st.window_start_ms is not None and st.last_ms - st.window_start_ms >= need_ms
                       for st in (self.att_stats, self.pos_stats))

        self.session.wait_until(measured, s.telemetry_timeout_s)
        need = s.min_rate_fraction * self.cfg.rate_hz
        for name, st in (("ATTITUDE", self.att_stats), ("LOCAL_POSITION_NED", self.pos_stats)):
            r = st.rate_hz()
            if r < need:
                raise SessionError(
                    ExitCode.TELEMETRY,
                    f"telemetry too slow: {name} at {r:.1f} Hz on the vehicle clock, need >= {need:.1f} Hz "
                    f"({s.min_rate_fraction:g} x {self.cfg.rate_hz:g} Hz requested; {st.window_count + 1} samples "
                    f"from time_boot_ms {st.window_start_ms} to {st.last_ms})",
                )
            log.info("%s rate %.1f Hz (vehicle clock)", name, r)
        self._streams_established = True
        self.watchdogs.arm()

    def _wait_obstacles_and_stream(self) -> None:
        """Moving obstacles' streams must be there before we fly; then stream setpoints for
        ``stream_before_offboard_s`` of vehicle time before asking for OFFBOARD."""
        s = self.cfg.session
        if self.trackers:
            ok = self.session.wait_until(lambda: all(t.initialised for t in self.trackers.values()), s.telemetry_timeout_s)
            if not ok:
                missing = sorted(k for k, t in self.trackers.items() if not t.initialised)
                raise SessionError(
                    ExitCode.TELEMETRY,
                    f"telemetry missing: no LOCAL_POSITION_NED from moving obstacle sysid(s) {missing} (compid 196) "
                    f"within {s.telemetry_timeout_s:g} s",
                )
        need_ms = s.stream_before_offboard_s * 1000.0

        def streamed_since_start() -> bool:
            start = self._stream_start_ms()
            return start is not None and self.latest_ms is not None and self.latest_ms - start >= need_ms

        def streamed() -> bool:
            return self.first_setpoint_ms is not None and self.latest_ms is not None \
                and self.latest_ms - self.first_setpoint_ms >= need_ms

        self.session.wait_until(streamed_since_start, s.telemetry_timeout_s + s.stream_before_offboard_s * 10.0
                                + HELD_RESTART_FALLBACK_MS / 1000.0)
        self._restart_closed = True
        if not streamed():
            raise SessionError(ExitCode.TELEMETRY, "could not stream setpoints for the required time before OFFBOARD")

    def _stream_start_ms(self) -> int | None:
        """What the stream before OFFBOARD is counted from: the held restart, else the first setpoint (later by
        HELD_RESTART_FALLBACK_MS while a held estimate still waits for its restart)."""
        if self.held_restart_ms is not None or self.first_setpoint_ms is None:
            return self.held_restart_ms
        if self.ekf.held and self.rtt is not None:
            return self.first_setpoint_ms + HELD_RESTART_FALLBACK_MS
        return self.first_setpoint_ms

    def _check_autopilot_params(self) -> None:
        """The profile's start-up parameter checks. ArduPilot reads SET_ATTITUDE_TARGET's thrust as a climb rate
        unless GUID_OPTIONS bit 3 (8) is set: refuse to fly without it. ArduPilot's GUID_TIMEOUT must be short
        (:meth:`_check_guid_timeout`); PX4's COM_OF_LOSS_T is read for the log and the summary (one attempt, optional)."""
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
        if self.profile == "ardupilot":
            self._check_guid_timeout()
            if self.cfg.estimator.accuracy_margin_sigma > 0.0:
                self._read_ardupilot_scale()
            return
        if self.profile == "px4":
            attempts = self.session.command_attempts
            self.session.command_attempts = 1
            try:
                got = self.session.read_param("COM_OF_LOSS_T")
            finally:
                self.session.command_attempts = attempts
            if got is not None:
                self.autopilot_params["COM_OF_LOSS_T"] = got[0]
                log.info("px4 offboard-loss failsafe: COM_OF_LOSS_T = %g s", got[0])
            else:
                log.warning("px4 did not answer PARAM_REQUEST_READ COM_OF_LOSS_T: its offboard-loss timing is unknown")

    def _read_ardupilot_scale(self) -> None:
        """The margin on ArduPilot: EKF3's gates and noises (margin.ArduPilotInnovationScale), ArduPilot's defaults
        for any not answered; EKF_STATUS_REPORT asked for at 2 Hz (the ratios are turned into metres with them)."""
        values = {}
        for name, attr in ARDUPILOT_SCALE_PARAMS.items():
            got = self.session.read_param(name)
            if got is None or not (math.isfinite(got[0]) and got[0] > 0.0):
                log.warning("ArduPilot: %s not answered (or not > 0): its default %g is used for the margin", name,
                            getattr(self.ardupilot_scale, attr))
                continue
            values[attr] = float(got[0])
            self.autopilot_params[name] = float(got[0])
        self.ardupilot_scale = ArduPilotInnovationScale(**values)
        res = self.session.set_message_interval(MSG_ID_EKF_STATUS_REPORT, 2.0)
        if res != 0:
            log.warning("SET_MESSAGE_INTERVAL EKF_STATUS_REPORT at 2 Hz: %s: the margin stays 0 until one arrives",
                        "no ACK" if res is None else f"result {res}")
        log.info("ArduPilot margin: %g sigma of EKF_STATUS_REPORT's ratios x %s", self.cfg.estimator.accuracy_margin_sigma,
                 self.ardupilot_scale)

    def _check_guid_timeout(self) -> None:
        """ArduCopter's GUIDED keeps flying our last body rates and thrust until no attitude target came for
        GUID_TIMEOUT, then levels and holds its altitude (ArduCopter/mode_guided.cpp, angle_control_run;
        docs/sitl-ardupilot.md): with the default 3 s a frozen companion flew SITL into the ground. Longer than
        ``ardupilot.max_guid_timeout_s`` (or not answered): set to ``ardupilot.set_guid_timeout_s`` and confirmed,
        or refused (exit 5) when that is 0 or the vehicle does not confirm it."""
        ap = self.cfg.autopilot
        limit, target = ap.ardupilot_max_guid_timeout_s, ap.ardupilot_set_guid_timeout_s
        got = self.session.read_param("GUID_TIMEOUT")
        have = None if got is None else float(got[0])
        if have is not None and have <= limit + 1e-6:
            self.autopilot_params["GUID_TIMEOUT"] = have
            log.info("ardupilot offboard-loss failsafe: GUID_TIMEOUT = %g s (limit %g s)", have, limit)
            return
        said = "not answered" if have is None else f"{have:g} s"
        why = (f"ArduPilot: GUID_TIMEOUT = {said}, longer than autopilot.ardupilot.max_guid_timeout_s = {limit:g} s "
               f"allows: GUIDED would fly our last body rates that long if this process stopped")
        if target <= 0.0:
            raise SessionError(ExitCode.REFUSED, f"{why}; refusing to fly. Set it on the vehicle (e.g. MAVProxy: param "
                                                 f"set GUID_TIMEOUT {min(0.3, limit):g})")
        conf = self.session.write_param("GUID_TIMEOUT", target, MAV_PARAM_TYPE_REAL32)
        if conf is None:
            raise SessionError(ExitCode.REFUSED, f"{why}; PARAM_SET GUID_TIMEOUT {target:g} was not confirmed; "
                                                 f"refusing to fly. Set it on the vehicle (e.g. MAVProxy: param set "
                                                 f"GUID_TIMEOUT {target:g})")
        self.autopilot_params["GUID_TIMEOUT"] = float(conf)
        self.autopilot_params["GUID_TIMEOUT_before"] = -1.0 if have is None else have
        log.warning("%s; set to %g s (autopilot.ardupilot.set_guid_timeout_s; ArduPilot keeps it)", why, conf)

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

    # ------------------------------------------------------------------------------------ hand-shake, mission, end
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
        hb = self.session.vehicle.heartbeat
        self._stage("arm/mode", f"{'armed' if hb and hb.armed else '?'}, {hb.mode_name() if hb else '?'}")

    def _mission(self) -> None:
        while not self.mission_done:
            self._pump(0.05)

    def _end_action(self) -> None:
        s = self.cfg.session
        self._ending = True  # a mode change away from OFFBOARD is ours now
        if self.profile == "ardupilot":
            # a reference that ends in motion (a harmonic track) is handed over at speed: brake first (at once
            # to LOITER when already at rest, as at a setpoint's goal)
            self.session.brake_then_hold(self._at_rest, self.cfg.autopilot.ardupilot_abort_brake_s)
        else:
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
                    if self.profile == "ardupilot" and self._offboard_commanded:
                        done = self.session.brake_then_hold(self._at_rest, self.cfg.autopilot.ardupilot_abort_brake_s)
                        done += ", streaming stopped"
                    else:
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

    def _at_rest(self) -> bool:
        """The latest LOCAL_POSITION_NED's in-plane speed is below AT_REST_M_S."""
        p = self._last_pos
        return p is not None and math.hypot(p.vx_m_s, p.vy_m_s) < AT_REST_M_S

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

    def _fly(self) -> tuple[ExitCode, str]:
        """Start-up to end action; every way out ends the session safely. Returns (exit code, message)."""
        code, message = ExitCode.OK, "mission complete"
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
        return code, message
