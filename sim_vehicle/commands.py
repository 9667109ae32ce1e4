"""The vehicle's inbound MAVLink: every decoded message goes through :meth:`CommandHandler.dispatch`, which
counts and drops bad frames, unsigned / badly signed / replayed frames (when signing is required), our own
echoed frames and messages for other systems, then hands the rest to one handler per message type:
setpoints, COMMAND_LONG / COMMAND_INT, SET_MODE, parameters, TIMESYNC, MISSION_REQUEST_LIST, HEARTBEAT.
Bad input is counted and dropped, never a crash.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Callable

from sim_vehicle.autopilot import (
    FORCE_DISARM_MAGIC,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_UNSUPPORTED,
    Autopilot,
    mode_from_custom,
    mode_from_px4,
)
from sim_vehicle.clock import Pacer, VehicleClock
from sim_vehicle.fastpack import VERDICT_OK, VERDICT_UNSIGNED, SignatureVerifier
from sim_vehicle.params import ParamTable
from sim_vehicle.protocol import (
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_NAV_LAND,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
)
from sim_vehicle.streams import TelemetryStreams

log = logging.getLogger("sim_vehicle")


def _param(v: float, default: float = 0.0) -> float:
    """COMMAND_LONG parameter; NaN means unset."""
    return default if v is None or not math.isfinite(v) else v


def _for_us(target_system: int, target_component: int | None = None) -> bool:
    if target_system not in (0, VEHICLE_SYSID):
        return False
    return target_component is None or target_component in (0, VEHICLE_COMPID)


class CommandHandler:
    """Inbound messages to the autopilot, the streams and the parameter table; the counters of what was
    dropped. ``verifier`` (with a signing key) checks every frame; ``require_signing`` refuses unsigned ones."""

    def __init__(self, autopilot: Autopilot, plant: Any, clock: VehicleClock, pacer: Pacer,
                 streams: TelemetryStreams, param_table: ParamTable, ardupilot: bool,
                 verifier: SignatureVerifier | None, require_signing: bool) -> None:
        self.autopilot, self.plant, self.clock, self.pacer = autopilot, plant, clock, pacer
        self.streams, self.param_table, self.ardupilot = streams, param_table, ardupilot
        self.verifier, self.require_signing = verifier, require_signing
        self.bad_frames = 0
        self.rejected_v1 = 0  # MAVLink 1 frames refused
        self.ignored_messages = 0
        self.accepted_unsigned = 0
        self.peers: set[tuple[int, int]] = set()
        self.handlers: dict[str, Callable[[Any], None]] = {
            "SET_ATTITUDE_TARGET": self._on_setpoint,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "HEARTBEAT": self._on_heartbeat,
        }

    @property
    def mav(self) -> Any:
        return self.streams.mav

    def dispatch(self, msg: Any) -> None:
        if msg is None:
            self.bad_frames += 1
            return
        try:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.bad_frames += 1
                return
            if msg.get_msgbuf()[:1] == b"\xfe":  # MAVLink 1: refused, never acted on (MAVLink 2 only)
                self.rejected_v1 += 1
                return
            if self.verifier is not None and not self._signature_accepted(msg):
                return
            src, comp = msg.get_srcSystem(), msg.get_srcComponent()
            if src == VEHICLE_SYSID and comp == VEHICLE_COMPID:
                return  # our own frames echoed back (e.g. by a router)
            h = self.handlers.get(mtype)
            if h is None:
                self.ignored_messages += 1
                return
            h(msg)
        except Exception as exc:  # bad input is counted and dropped, never a crash
            self.bad_frames += 1
            log.warning("dropped a message that could not be handled: %r (%s)", msg, exc)

    def _signature_accepted(self, msg: Any) -> bool:
        assert self.verifier is not None
        verdict = self.verifier.check(msg)
        if verdict == VERDICT_OK:
            peer = getattr(msg, "_peer", None)
            if peer is not None:
                peer[0].remember_peer(peer[1])
            return True
        if verdict == VERDICT_UNSIGNED and not self.require_signing:
            self.accepted_unsigned += 1
            return True
        refused = sum(v for k, v in self.verifier.counts.items() if k != VERDICT_OK)
        if refused <= 5 or refused % 100 == 0:
            log.warning("refused a %s frame (%s from %d/%d): %d refused so far", verdict.replace("_", " "),
                        msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), refused)
        return False

    def _on_heartbeat(self, msg: Any) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if key not in self.peers:
            self.peers.add(key)
            log.info("heard system %d component %d (type %d)", key[0], key[1], msg.type)

    def _on_setpoint(self, msg: Any) -> None:
        if not _for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        ok = self.autopilot.setpoint(self.clock.vehicle_time_s(), float(msg.body_roll_rate),
                                     float(msg.body_pitch_rate), float(msg.body_yaw_rate), float(msg.thrust),
                                     int(msg.type_mask))
        if ok:
            self.pacer.setpoint_accepted(msg.time_boot_ms)

    # ----------------------------------------------------------------------------------- commands
    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _on_command_long(self, msg: Any) -> None:
        if not _for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, msg.command, self._command(msg.command, params, msg))

    def _on_command_int(self, msg: Any) -> None:
        if not _for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._ack(msg, msg.command, self._command(msg.command, params, msg))

    def _command(self, command: int, params: tuple[float, ...], msg: Any) -> int:
        """One COMMAND_LONG / COMMAND_INT (params 1..7 as a tuple); the MAV_RESULT to ack."""
        ap = self.autopilot
        t_s = self.clock.vehicle_time_s()
        if command == CMD_ARM_DISARM:
            if not math.isfinite(params[0]):
                return RESULT_DENIED
            return ap.command_arm(params[0] >= 0.5, _param(params[1]) == FORCE_DISARM_MAGIC, t_s,
                                  self.plant.on_ground or not ap.mission_started)
        if command == CMD_DO_SET_MODE:
            return self._do_set_mode(params, t_s)
        if command == CMD_NAV_LAND:
            return ap.command_land(t_s)
        if command == CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(_param(params[0], -1)), _param(params[1], 0.0))
        if command == CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(_param(params[0], -1))
            if msg_id not in self.streams.intervals:
                return RESULT_UNSUPPORTED
            self.mav.message_interval_send(msg_id, self.streams.interval_us(msg_id))
            return RESULT_ACCEPTED
        if command == CMD_REQUEST_MESSAGE:
            return RESULT_ACCEPTED if self.streams.send_by_id(int(_param(params[0], -1))) else RESULT_UNSUPPORTED
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.streams.send_autopilot_version()
            return RESULT_ACCEPTED
        log.info("command %d from %d/%d: unsupported", command, msg.get_srcSystem(), msg.get_srcComponent())
        return RESULT_UNSUPPORTED

    def _do_set_mode(self, params: tuple[float, ...], t_s: float) -> int:
        ap = self.autopilot
        base = int(_param(params[0]))
        if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            ap.say(2, "Mode change denied: custom mode flag not set")
            return RESULT_DENIED
        if self.ardupilot:
            return ap.command_mode_ardupilot(int(_param(params[1], -1)), t_s)
        return ap.command_mode(mode_from_px4(int(_param(params[1])), int(_param(params[2]))), t_s)

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        streams = self.streams
        if msg_id not in streams.intervals:
            return RESULT_UNSUPPORTED
        if interval_us < 0:
            every = 0
        elif interval_us == 0:
            every = streams.default_intervals[msg_id]
        else:
            every = max(1, int(round(interval_us * 1e-6 / self.clock.period_s)))
        if every != streams.intervals[msg_id]:
            log.info("message %d interval: every %d period(s)%s", msg_id, every, " (off)" if every == 0 else "")
        streams.set_interval(msg_id, every)
        return RESULT_ACCEPTED

    def _on_set_mode(self, msg: Any) -> None:
        if not _for_us(msg.target_system):  # 0 is a broadcast, as for COMMAND_LONG
            self.ignored_messages += 1
            return
        if not msg.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.autopilot.say(2, "Mode change denied: custom mode flag not set")
            result = RESULT_DENIED
        elif self.ardupilot:
            result = self.autopilot.command_mode_ardupilot(int(msg.custom_mode), self.clock.vehicle_time_s())
        else:
            result = self.autopilot.command_mode(mode_from_custom(int(msg.custom_mode)), self.clock.vehicle_time_s())
        self._ack(msg, CMD_DO_SET_MODE, result)

    # ----------------------------------------------------------------------------------- parameters
    def _on_param_list(self, msg: Any) -> None:
        if _for_us(msg.target_system):
            for i in range(len(self.param_table)):
                self.param_table.send_value(self.mav, i)

    def _on_param_read(self, msg: Any) -> None:
        if _for_us(msg.target_system):
            i = self.param_table.index(msg.param_id, msg.param_index)
            if i is not None:
                self.param_table.send_value(self.mav, i)

    def _on_param_set(self, msg: Any) -> None:
        if _for_us(msg.target_system):
            i = self.param_table.index(msg.param_id, -1)
            if i is not None:
                self.param_table.set(i, float(msg.param_value))
                self.param_table.send_value(self.mav, i)  # an unchanged value tells the sender it did not take

    # ----------------------------------------------------------------------------------- other
    def _on_timesync(self, msg: Any) -> None:
        clock = self.clock
        if msg.tc1 != 0:
            return
        # A lockstep vehicle's clock stands still only while it waits for the period's setpoint; in a paced
        # period (before the stream is in step) it runs, so the reply says how far (Pacer.in_period_ns). A round
        # trip of 0 then means: this request came while the vehicle waited, so the next period it sends is the
        # next one, and the client's held restart there matches this anchor (docs/defects-19.md, session 6).
        into_ns = self.pacer.in_period_ns(int(round(clock.substeps * clock.ms_per_tick * 1e6)))
        if into_ns == 0 and self.streams.noise_anchor_tick is None and clock.mission_start_tick is None \
                and msg.ts1 == clock.time_boot_ms() * 1_000_000:
            self.streams.anchor_noise(clock.time_boot_ms())
        # tc1 = 0 would read as a request: at boot the vehicle clock is 0, so never send less than 1 ns
        self.mav.timesync_send(max(1, clock.time_boot_ns() + into_ns), msg.ts1)

    def _on_mission_request_list(self, msg: Any) -> None:
        if _for_us(msg.target_system):
            self.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                        getattr(msg, "mission_type", 0))

    def signing_counters(self) -> dict[str, Any]:
        """Inbound frames refused by class (all 0 without a key), for the summary."""
        c = self.verifier.counts if self.verifier is not None else {}
        return {
            "signing": "required" if self.require_signing else ("signing" if self.verifier else "off"),
            "rejected_unsigned": c.get(VERDICT_UNSIGNED, 0) if self.require_signing else 0,
            "rejected_bad_signature": c.get("bad_signature", 0),
            "rejected_replay": c.get("replay", 0),
            "accepted_signed": c.get(VERDICT_OK, 0),
            "accepted_unsigned": self.accepted_unsigned,
        }
