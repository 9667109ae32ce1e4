"""The vehicle's outbound MAVLink: the per-period telemetry (obstacles' LOCAL_POSITION_NED, the vehicle's
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, stamped with the period's time), the slow streams
(HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION at their intervals), the messages sent on request,
STATUSTEXT notices, and the signing of every frame sent. Everything is written to one :class:`Batch`; the
server flushes it to the endpoints.
"""

from __future__ import annotations

import logging

from typing import Any, Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle import frames
from sim_vehicle.autopilot import MODE_LAND, Autopilot, px4_custom_mode
from sim_vehicle.clock import VehicleClock
from sim_vehicle.config import ScenarioWorld, VehicleConfig
from sim_vehicle.endpoints import Batch
from sim_vehicle.fastpack import FastSender, signing_timestamp
from sim_vehicle.physics3d import PlaneFrame, quat_from_euler
from sim_vehicle.protocol import (
    CAPABILITIES,
    GEOFENCE_BIT,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_INVALID,
    MAV_AUTOPILOT_PX4,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_LANDING,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_STATE_ACTIVE,
    MAV_STATE_STANDBY,
    MAV_TYPE_GENERIC,
    MAV_TYPE_QUADROTOR,
    MSG_ATTITUDE,
    MSG_ATTITUDE_QUATERNION,
    MSG_AUTOPILOT_VERSION,
    MSG_EXTENDED_SYS_STATE,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_SYS_STATUS,
    OBSTACLE_COMPID,
    PREARM_CHECK_BIT,
    SENSORS_PRESENT,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
)
from sim_vehicle.world import World

_ZERO_Q = (0.0, 0.0, 0.0, 0.0)
_SLOW_STREAMS = (MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE, MSG_HOME_POSITION)


log = logging.getLogger("sim_vehicle")


class TelemetryStreams:
    """The encoders (the vehicle's, and one per moving obstacle with its own sysid), the stream intervals in
    control periods (0: off), and what is sent each period. ``unix_clock`` serves only the signing
    timestamps (10 us units since 2015, GMT)."""

    def __init__(self, cfg: VehicleConfig, scenario: ScenarioWorld, world: World, frame: PlaneFrame,
                 clock: VehicleClock, autopilot: Autopilot, plant: Any, sensors: Any, batch: Batch,
                 mute_position: bool, mute_attitude: bool, unix_clock: Callable[[], float]) -> None:
        self.cfg, self.scenario, self.world, self.frame = cfg, scenario, world, frame
        self.clock, self.autopilot, self.plant, self.sensors = clock, autopilot, plant, sensors
        self.noise_anchor_tick: int | None = None  # pre-mission: the period of the first in-period TIMESYNC
        self.noise_anchor_seed: object = 0  # the sensors' sequence from the anchor on (the server sets it)
        self.mute_position, self.mute_attitude = mute_position, mute_attitude
        self.unix_clock = unix_clock
        self.dynamics_3d = cfg.dynamics == "3d"
        self.ardupilot = cfg.autopilot.profile == "ardupilot"
        self.planar_heading = not self.dynamics_3d and cfg.plane.heading_rad != 0.0
        self._init_intervals(cfg)
        self.mav = mavlink2.MAVLink(batch, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.obstacle_mavs = {
            o.id: mavlink2.MAVLink(batch, srcSystem=o.mavlink_sysid, srcComponent=OBSTACLE_COMPID)
            for o in world.moving
        }
        self.signing_states: list[Any] = []
        if cfg.security.enabled:
            self._sign_outgoing(cfg.security)
        self._fast_lpn = FastSender(self.mav, mavlink2.MAVLink_local_position_ned_message)
        self._fast_aq = FastSender(self.mav, mavlink2.MAVLink_attitude_quaternion_message)
        self._fast_att = FastSender(self.mav, mavlink2.MAVLink_attitude_message)
        self._fast_obstacle_lpn = {
            oid: FastSender(m, mavlink2.MAVLink_local_position_ned_message) for oid, m in self.obstacle_mavs.items()
        }

    def _init_intervals(self, cfg: VehicleConfig) -> None:
        t = cfg.timing
        one_hz = max(1, int(round(t.control_rate_hz)))
        self.heartbeat_every = one_hz
        self.intervals: dict[int, int] = {
            MSG_ATTITUDE: int(round(t.control_rate_hz / cfg.sensors.attitude_rate_hz)),
            MSG_ATTITUDE_QUATERNION: int(round(t.control_rate_hz / cfg.sensors.attitude_rate_hz)),
            MSG_LOCAL_POSITION_NED: int(round(t.control_rate_hz / cfg.sensors.position_rate_hz)),
            MSG_SYS_STATUS: one_hz,
            MSG_EXTENDED_SYS_STATE: one_hz,
            MSG_HOME_POSITION: 0,
        }
        self.default_intervals = dict(self.intervals)
        self.obstacle_every = self.intervals[MSG_LOCAL_POSITION_NED]

    def _sign_outgoing(self, sec: Any) -> None:
        """Every frame sent, the vehicle's and its obstacles', signed with the key and link id."""
        ts0 = signing_timestamp(self.unix_clock())
        for m in (self.mav, *self.obstacle_mavs.values()):
            m.signing.secret_key = sec.signing_key
            m.signing.sign_outgoing = True
            m.signing.link_id = sec.link_id
            m.signing.timestamp = ts0
            self.signing_states.append(m.signing)

    # ------------------------------------------------------------------------------- intervals
    def set_interval(self, msg_id: int, every: int) -> None:
        self.intervals[msg_id] = every

    def interval_us(self, msg_id: int) -> int:
        """A stream's interval as MESSAGE_INTERVAL states it (-1: off)."""
        e = self.intervals[msg_id]
        return int(round(e * self.clock.period_s * 1e6)) if e > 0 else -1

    # ------------------------------------------------------------------------------- one period
    def emit_period(self) -> int | None:
        """The period's telemetry into the batch; the time_boot_ms of the ATTITUDE sent (the lockstep
        client answers it), None when no ATTITUDE was due."""
        self._signing_timestamps_to_wall_clock()
        k = self.clock.period_index()
        t_ms = self.clock.time_boot_ms()
        hb = k % self.heartbeat_every == 0
        self.drain_notices()
        if hb or self.autopilot.changed:
            self.send_heartbeat()
        if hb:
            for o in self.world.moving:
                self.obstacle_mavs[o.id].heartbeat_send(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0,
                                                        MAV_STATE_ACTIVE, 3)
        iv = self.intervals
        for msg_id in _SLOW_STREAMS:
            e = iv[msg_id]
            if e > 0 and k % e == 0:
                self.send_by_id(msg_id)
        e_pos, e_aq, e_att = iv[MSG_LOCAL_POSITION_NED], iv[MSG_ATTITUDE_QUATERNION], iv[MSG_ATTITUDE]
        send_pos = e_pos > 0 and k % e_pos == 0 and not self.mute_position
        send_aq = e_aq > 0 and k % e_aq == 0 and not self.mute_attitude
        send_att = e_att > 0 and k % e_att == 0 and not self.mute_attitude
        if self.world.moving and k % self.obstacle_every == 0:
            self._send_obstacles(t_ms)
        if send_pos or send_aq or send_att:
            meas = self.measure()
            if send_pos:
                self.send_vehicle_stream(MSG_LOCAL_POSITION_NED, t_ms, meas)
            if send_aq:
                self.send_vehicle_stream(MSG_ATTITUDE_QUATERNION, t_ms, meas)
            if send_att:
                self.send_vehicle_stream(MSG_ATTITUDE, t_ms, meas)
        return t_ms if send_att else None

    def _signing_timestamps_to_wall_clock(self) -> None:
        # The spec's rule: a signing timestamp never falls behind the wall clock (it runs ahead only
        # while more than 100 000 frames a second are sent); +1 per frame is pymavlink's and fastpack's.
        if self.signing_states:
            now_ts = signing_timestamp(self.unix_clock())
            for st in self.signing_states:
                if st.timestamp < now_ts:
                    st.timestamp = now_ts

    def _send_obstacles(self, t_ms: int) -> None:
        ap, clock = self.autopilot, self.clock
        frozen = not ap.mission_started or clock.mission_start_tick is None or clock.tick < clock.mission_start_tick
        t_m = clock.mission_time_s() if not frozen else 0.0
        for o in self.world.moving:
            cx, cy = self.world.center(o, t_m)
            vx, vy = self.world.velocity(o, t_m, frozen)
            if self.dynamics_3d or self.planar_heading:
                n, e, d = self.frame.to_ned(cx, cy)
                vn, ve, vd = self.frame.velocity_to_ned(vx, vy)
            else:
                n, e, d = frames.position_to_ned(cx, cy)
                vn, ve, vd = frames.velocity_to_ned(vx, vy)
            self._fast_obstacle_lpn[o.id].send(t_ms, n, e, d, vn, ve, vd)

    def drain_notices(self) -> None:
        ap = self.autopilot
        for sev, text in ap.outbox:
            self.mav.statustext_send(sev, text.encode("ascii", "replace"))
        ap.outbox.clear()

    # ------------------------------------------------------------------------------- messages
    def send_heartbeat(self) -> None:
        ap = self.autopilot
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        if self.ardupilot:
            autopilot, custom = MAV_AUTOPILOT_ARDUPILOTMEGA, ap.ap_mode_number
        else:
            autopilot, custom = MAV_AUTOPILOT_PX4, px4_custom_mode(ap.mode)
        self.mav.heartbeat_send(MAV_TYPE_QUADROTOR, autopilot, base, custom,
                                MAV_STATE_ACTIVE if ap.armed else MAV_STATE_STANDBY, 3)
        ap.changed = False

    def _landed_state(self) -> int:
        ap = self.autopilot
        if not ap.armed or (ap.mission_started and self.plant.on_ground):
            return MAV_LANDED_STATE_ON_GROUND
        if ap.mode == MODE_LAND:
            return MAV_LANDED_STATE_LANDING
        return MAV_LANDED_STATE_IN_AIR

    def _send_sys_status(self) -> None:
        bits = SENSORS_PRESENT | PREARM_CHECK_BIT
        self.mav.sys_status_send(bits, bits, bits | GEOFENCE_BIT, 0, 12600, -1, -1, 0, 0, 0, 0, 0, 0)

    def _send_home(self) -> None:
        x, y = self.scenario.initial_state[0], self.scenario.initial_state[1]
        n, e, d = self.frame.to_ned(x, y) if (self.dynamics_3d or self.planar_heading) else frames.position_to_ned(x, y)
        self.mav.home_position_send(0, 0, 0, n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    int(self.clock.vehicle_time_s() * 1e6))

    def send_autopilot_version(self) -> None:
        self.mav.autopilot_version_send(CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0,
                                        [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5349_4D56_4548_0001)

    def send_by_id(self, msg_id: int) -> bool:
        """One message now (REQUEST_MESSAGE, and the slow streams); False for an id not served."""
        if msg_id == MSG_HEARTBEAT:
            self.send_heartbeat()
        elif msg_id == MSG_SYS_STATUS:
            self._send_sys_status()
        elif msg_id == MSG_EXTENDED_SYS_STATE:
            self.mav.extended_sys_state_send(0, self._landed_state())
        elif msg_id == MSG_HOME_POSITION:
            self._send_home()
        elif msg_id == MSG_AUTOPILOT_VERSION:
            self.send_autopilot_version()
        elif msg_id in (MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED):
            self.send_vehicle_stream(msg_id, self.clock.time_boot_ms(), self.measure())
        else:
            return False
        return True

    # ------------------------------------------------------------------------------- vehicle state
    def measure(self) -> tuple[float, ...]:
        """The sensors' reading of the plant now (planar: x, y, vx, vy, θ, ω; 3D: NED position, velocity,
        roll, pitch, yaw, body rates)."""
        # The noise row is the period's index from mission start, or before it from the noise anchor (the
        # period of the first in-period TIMESYNC): a function of the seed and vehicle time alone, however long
        # the wall-clock handshake took (a repeated measurement in one period repeats its noise).
        pl, clock = self.plant, self.clock
        start, anchor = clock.mission_start_tick, self.noise_anchor_tick
        if start is not None and clock.tick >= start:
            row: int | None = (clock.tick - start) // clock.substeps
        elif anchor is not None:
            row = max((clock.tick - anchor) // clock.substeps - 1, 0)  # (a repeat in the anchor's period: row 0)
        else:
            row = None
        if not self.dynamics_3d:
            return self.sensors.measure(pl.state, row)
        roll, pitch, yaw = pl.euler()
        return self.sensors.measure((pl.n, pl.e, pl.d, pl.vn, pl.ve, pl.vd, roll, pitch, yaw, pl.wx, pl.wy, pl.wz),
                                    row)

    def anchor_noise(self, answered_ms: int) -> None:
        """Before mission start, from the first TIMESYNC request that names the period it arrived in (a client
        answering in step with us): the noise of the k-th period after it is row k − 1 of its own sequence
        (``measure``), a function of the seed and vehicle time alone."""
        self.noise_anchor_tick = int(round(answered_ms / self.clock.ms_per_tick))
        self.sensors.reseed(self.noise_anchor_seed)
        log.info("in-period TIMESYNC for time_boot_ms %d: pre-mission noise from the next period on is a function "
                 "of the seed and vehicle time", answered_ms)

    def send_vehicle_stream(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        if self.dynamics_3d:
            self._send_vehicle_stream_3d(msg_id, t_ms, meas)
        elif self.planar_heading:
            self._send_vehicle_stream_heading(msg_id, t_ms, meas)
        else:
            self._send_vehicle_stream_planar(msg_id, t_ms, meas)

    def _send_vehicle_stream_planar(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        x, y, vx, vy, th, w = meas
        if msg_id == MSG_LOCAL_POSITION_NED:
            n, e, d = frames.position_to_ned(x, y)
            vn, ve, vd = frames.velocity_to_ned(vx, vy)
            self._fast_lpn.send(t_ms, n, e, d, vn, ve, vd)
        else:
            pitch = frames.theta_to_pitch(th)
            q = frames.theta_rate_to_pitchspeed(w)
            if msg_id == MSG_ATTITUDE_QUATERNION:
                qw, qx, qy, qz = frames.pitch_quaternion(pitch)
                self._fast_aq.send(t_ms, qw, qx, qy, qz, 0.0, q, 0.0, _ZERO_Q)
            else:
                self._fast_att.send(t_ms, 0.0, pitch, 0.0, 0.0, q, 0.0)

    def _send_vehicle_stream_heading(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        """The plane at a heading: the planar vehicle yawed to it, in the plane."""
        x, y, vx, vy, th, w = meas
        fr = self.frame
        if msg_id == MSG_LOCAL_POSITION_NED:
            self._fast_lpn.send(t_ms, *fr.to_ned(x, y), *fr.velocity_to_ned(vx, vy))
            return
        pitch, q, yaw = frames.theta_to_pitch(th), frames.theta_rate_to_pitchspeed(w), fr.heading_rad
        if msg_id == MSG_ATTITUDE_QUATERNION:
            self._fast_aq.send(t_ms, *quat_from_euler(0.0, pitch, yaw), 0.0, q, 0.0, _ZERO_Q)
        else:
            self._fast_att.send(t_ms, 0.0, pitch, yaw, 0.0, q, 0.0)

    def _send_vehicle_stream_3d(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = meas
        if msg_id == MSG_LOCAL_POSITION_NED:
            self._fast_lpn.send(t_ms, n, e, d, vn, ve, vd)
            return
        yaw = frames.wrap_angle_rad(yaw)
        if msg_id == MSG_ATTITUDE_QUATERNION:  # the quaternion of the (noisy) Euler angles sent in ATTITUDE
            self._fast_aq.send(t_ms, *quat_from_euler(roll, pitch, yaw), p, q, r, _ZERO_Q)
        else:
            self._fast_att.send(t_ms, roll, pitch, yaw, p, q, r)
