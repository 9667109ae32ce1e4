"""The MAVLink server and the time loop: the vehicle as a PX4 (or ArduCopter, ``autopilot.profile``)
autopilot on an onboard link, with the planar or the 3D plant (``vehicle.dynamics``).

One thread. Each control period (vehicle time T): autopilot checks → telemetry stamped T (obstacles'
LOCAL_POSITION_NED, the vehicle's LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, in that order, in one
datagram) → wait (lockstep: for the setpoint stamped T, or a wall-clock timeout; otherwise: paced to the
wall clock at the speed-up factor), handling every inbound message as it arrives → integrate [T, T + dt]
on the physics grid (RK4), writing the truth log. See docs/interfaces.md.

MAVLink 2 signing (``security`` in config/vehicle.yaml, mavlink.md "Security"): with a key every frame sent
is signed (the vehicle's and its obstacles' streams); with ``require_signing`` every inbound frame that is
unsigned, badly signed or a replay (timestamp not newer than the last accepted on its (link id, sysid,
compid) stream) is counted and dropped before any handler sees it: no effect, no COMMAND_ACK (the reference
C library drops such a frame inside its parser, so PX4 and ArduPilot answer nothing either).
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle import frames
from sim_vehicle.autopilot import (
    ardupilot_linearised_command,
    thrust_parameters,
    FORCE_DISARM_MAGIC,
    MODE_HOLD,
    MODE_LAND,
    MODE_OFFBOARD,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_UNSUPPORTED,
    Autopilot,
    Setpoint,
    State3D,
    climb_rate_demand,
    hold_3d,
    level_3d,
    level_planar,
    mode_from_custom,
    mode_from_px4,
    px4_custom_mode,
    vertical_thrust_n,
)
from sim_vehicle.config import ScenarioWorld, VehicleConfig
from sim_vehicle.fastpack import (
    VERDICT_OK,
    VERDICT_UNSIGNED,
    FastSender,
    SignatureVerifier,
    signing_timestamp,
)
from sim_vehicle.physics import Plant, PlantParams
from sim_vehicle.physics3d import (
    Plant3D,
    Plant3DParams,
    PlaneFrame,
    command_for_thrust,
    quat_from_euler,
    thrust_from_command,
    wrap_pi,
)
from sim_vehicle.sensors import Sensors, Sensors3D
from sim_vehicle.truth import COLUMNS_3D, TruthLog, write_summary
from sim_vehicle.world import World

log = logging.getLogger("sim_vehicle")

VEHICLE_SYSID, VEHICLE_COMPID = 1, 1
OBSTACLE_COMPID = 196  # MAV_COMP_ID_OBSTACLE_AVOIDANCE

MAV_TYPE_GENERIC, MAV_TYPE_QUADROTOR = 0, 2
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = 3, 12, 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED = 1, 128
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR, MAV_LANDED_STATE_LANDING = 1, 2, 4
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9

# SYS_STATUS sensor bits: gyro, accel, mag, baro, angular rate / attitude / xy control, motors, AHRS, pre-arm
_SENSORS = 1 | 2 | 4 | 8 | 1024 | 2048 | 4096 | 16384 | 32768 | 2097152
PREARM_CHECK_BIT = 268435456  # MAV_SYS_STATUS_PREARM_CHECK

MSG_SYS_STATUS, MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED = 1, 30, 31, 32
MSG_HEARTBEAT, MSG_AUTOPILOT_VERSION, MSG_HOME_POSITION, MSG_EXTENDED_SYS_STATE = 0, 148, 242, 245

CMD_NAV_LAND, CMD_DO_SET_MODE, CMD_ARM_DISARM = 21, 176, 400
CMD_GET_MESSAGE_INTERVAL, CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE = 510, 511, 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

# MAV_PROTOCOL_CAPABILITY: PARAM_FLOAT, COMMAND_INT, SET_ATTITUDE_TARGET, MAVLINK2
_CAPABILITIES = 2 | 8 | 128 | 8192
_ZERO_Q = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Injections:
    """Faults for the companion's session tests (``--inject``)."""

    refuse_arm: bool = False
    refuse_mode: bool = False
    mute_position: bool = False
    mute_attitude: bool = False
    silence_after_s: float | None = None


@dataclass(frozen=True)
class TimeMode:
    lockstep: bool = False
    speedup: float = 1.0

    def describe(self) -> str:
        pace = "real time" if self.speedup == 1.0 else f"speed-up {self.speedup:g}"
        return f"lockstep (else {pace})" if self.lockstep else pace


class _Batch:
    """The encoders' file: collects packed frames, flushed as one datagram to every endpoint."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.parts.append(buf)


class Endpoint:
    """One pymavlink transport (udpout:, udpin:, tcp:, tcpin:, serial) with its own MAVLink 2 parser."""

    def __init__(self, url: str, name: str) -> None:
        self.url = url
        self.name = name
        self.conn: Any = None
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        # With signing required, a udpin endpoint answers only peers that sent an authenticated frame (the
        # server calls remember_peer): pymavlink's udpin would answer every address it heard, so that each
        # spoofed source address would get a copy of everything sent, a flood of them multiplying the sends.
        self.authenticate_peers = False
        self._udpin = False
        self._datagrams = False

    def open(self) -> None:
        if self.url.startswith("tcpin:"):
            self.conn = TcpInConnection(self.url[len("tcpin:"):])
            return
        self.conn = mavutil.mavlink_connection(self.url, source_system=VEHICLE_SYSID,
                                               source_component=VEHICLE_COMPID)
        self._udpin = isinstance(self.conn, mavutil.mavudp) and bool(self.conn.udp_server)
        self._datagrams = isinstance(self.conn, mavutil.mavudp)

    def remember_peer(self, addr: Any) -> None:
        if addr is not None and self._udpin:
            self.conn.clients.add(addr)
            self.conn.clients_last_alive[addr] = time.time()

    def _recv(self) -> tuple[Any, Any]:
        """(data, peer address); the address only where the server decides which peers to answer."""
        if not (self.authenticate_peers and self._udpin):
            return self.conn.recv(65535), None
        try:
            return self.conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b"", None

    @property
    def fd(self) -> int:
        return self.conn.fd

    def recv_all(self) -> list[Any]:
        """Every message that is waiting (non-blocking)."""
        out: list[Any] = []
        for _ in range(256):
            try:
                data, addr = self._recv()
            except OSError:
                return out
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            if data is TCP_NEW_PEER:
                self.reset_parser()  # a new TCP client: no bytes of the last one's stream carry over
                continue
            parser = self.parser
            try:
                msgs = parser.parse_buffer(data)
            except Exception as exc:  # a malformed frame must never stop the vehicle
                log.debug("parse error on %s: %s", self.name, exc)
                msgs = [None]
            if self._datagrams and parser.buf_len() > 0:
                # A MAVLink frame never spans UDP datagrams: bytes left at a datagram's end are a broken
                # frame. Drop them (counted as a bad frame) so that they cannot swallow the start of the
                # next, good datagram, as a stream parser would.
                msgs = list(msgs or ()) + [None]
                parser.buf = bytearray()
                parser.buf_index = 0
                parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
            if msgs:
                if addr is not None:
                    for m in msgs:
                        if m is not None:
                            m._peer = (self, addr)
                out.extend(msgs)
        return out

    def reset_parser(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True

    def write(self, data: bytes) -> None:
        try:
            self.conn.write(data)
        except OSError as exc:
            log.debug("send failed on %s: %s", self.name, exc)

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass


TCP_NEW_PEER = b"\x00new-peer"  # a sentinel TcpInConnection.recv returns when a client has just connected


class TcpInConnection:
    """``tcpin:HOST:PORT``: a TCP server for one client at a time, as ArduPilot SITL serves 5760.

    pymavlink's mavtcpin is not used: it never notices an orderly close by the client (recv returns b''),
    so no second client could connect, and a partial non-blocking send would cut a frame in the byte
    stream. Here a closed or broken client frees the port for the next one, and what is sent is either
    queued whole or (when the client does not read and more than ``max_queue`` bytes wait) dropped whole.
    The byte stream is parsed by the endpoint's stream parser (frames may be split or merged by TCP).
    """

    max_queue = 1 << 20

    def __init__(self, address: str) -> None:
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise OSError(f"tcpin:{address}: expected tcpin:HOST:PORT")
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listen.bind((host, int(port)))
        self.listen.listen(1)
        self.listen.setblocking(False)
        self.port: Any = None
        self.peer: Any = None
        self._out = bytearray()
        self.clients_served = 0

    @property
    def fd(self) -> int:
        return self.port.fileno() if self.port is not None else self.listen.fileno()

    def _drop_client(self, why: str) -> None:
        log.info("tcpin: client %s gone (%s)", self.peer, why)
        try:
            self.port.close()
        except OSError:
            pass
        self.port = None
        self.peer = None
        self._out.clear()

    def recv(self, n: int) -> bytes:
        if self.port is None:
            try:
                conn, addr = self.listen.accept()
            except (BlockingIOError, InterruptedError):
                return b""
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.port, self.peer = conn, addr
            self.clients_served += 1
            log.info("tcpin: client %s connected", addr)
            return TCP_NEW_PEER
        try:
            data = self.port.recv(n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            self._drop_client(str(exc))
            return b""
        if not data:
            self._drop_client("closed")
        return data

    def write(self, data: bytes) -> None:
        if self.port is None:
            return
        if self._out:
            if len(self._out) + len(data) > self.max_queue:
                return  # the client does not read: drop whole datagrams, never part of a frame
            self._out += data
            data = bytes(self._out)
            self._out.clear()
        try:
            sent = self.port.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._drop_client(str(exc))
            return
        if sent < len(data):
            self._out += data[sent:]

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except OSError:
                pass
        self.listen.close()


def _p(v: float, default: float = 0.0) -> float:
    """COMMAND_LONG parameter; NaN means unset."""
    return default if v is None or not math.isfinite(v) else v


class VehicleServer:
    """The bundled vehicle. ``open()`` binds the endpoints; ``run()`` loops until stopped; ``close()``."""

    def __init__(self, cfg: VehicleConfig, scenario: ScenarioWorld, connect_urls: list[str], out_dir: str | Path,
                 *, seed: int = 0, time_mode: TimeMode = TimeMode(), duration_s: float | None = None,
                 inject: Injections = Injections(), wall_clock: Callable[[], float] = time.monotonic,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.out_dir = Path(out_dir)
        self.seed = int(seed)
        self.time_mode = time_mode
        self.duration_s = duration_s
        self.inject = inject
        self.wall = wall_clock
        self.unix_clock = unix_clock  # only for the signing timestamps (10 us units since 2015, GMT)
        self.endpoints = [Endpoint(u, "link" if i == 0 else f"gcs{i}") for i, u in enumerate(connect_urls)]

        t = cfg.timing
        self.substeps = t.substeps
        self.dt_s = 1.0 / t.physics_rate_hz
        self.period_s = self.substeps * self.dt_s
        self.control_rate_hz = t.control_rate_hz
        self.ms_per_tick = 1000.0 / t.physics_rate_hz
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

        self.params = PlantParams.from_config(cfg)
        self.dynamics_3d = cfg.dynamics == "3d"
        self.ardupilot = cfg.autopilot.profile == "ardupilot"
        # the plane in NED; the planar vehicle ignores the offset, at heading 0 it keeps its own frames path
        self.frame = PlaneFrame(cfg.plane, use_offset=self.dynamics_3d)
        self._planar_heading = not self.dynamics_3d and cfg.plane.heading_rad != 0.0
        self.world = World(scenario)
        seq = np.random.SeedSequence(self.seed)
        self._seed_children = seq.spawn(3)  # sensors before mission start, sensors from mission start, wind
        if self.dynamics_3d:
            d3 = cfg.dynamics_3d
            x0, y0, th0, vx0, vy0, w0 = scenario.initial_state
            self.params3d = Plant3DParams.from_config(cfg)
            self.plant: Any = Plant3D(
                self.params3d, self.frame.to_ned(x0, y0, d3.initial_lateral_m), self.frame.velocity_to_ned(vx0, vy0),
                quat_from_euler(d3.initial_roll_rad, -th0, cfg.plane.heading_rad + d3.initial_yaw_error_rad),
                (0.0, -w0, 0.0), scenario.ground_y_m, cfg.ground_impact_speed_m_s)
            self.sensors: Any = Sensors3D(cfg.sensors, np.random.default_rng(self._seed_children[0]),
                                          self.frame.un, self.frame.ue)
            self.max_abs_lateral_m = self.max_abs_roll_rad = self.max_abs_heading_error_rad = 0.0
        else:
            self.plant = Plant(self.params, scenario.initial_state, scenario.ground_y_m, cfg.ground_impact_speed_m_s)
            self.sensors = Sensors(cfg.sensors, np.random.default_rng(self._seed_children[0]))
        self.wind_rng = np.random.default_rng(self._seed_children[2])
        self.gust = [0.0, 0.0]
        self.autopilot = Autopilot(cfg.autopilot, cfg.airframe, refuse_arm=inject.refuse_arm,
                                   refuse_mode=inject.refuse_mode, actuator_delay_s=cfg.actuator_delay_s)
        self.thrust_n_per_unit = cfg.airframe.thrust_max_n * cfg.mismatch.thrust_scale
        self.thrust_curve_k = cfg.dynamics_3d.thrust_curve_factor if self.dynamics_3d else 0.0

        self._batch = _Batch()
        self.mav = mavlink2.MAVLink(self._batch, srcSystem=VEHICLE_SYSID, srcComponent=VEHICLE_COMPID)
        self.obstacle_mavs = {
            o.id: mavlink2.MAVLink(self._batch, srcSystem=o.mavlink_sysid, srcComponent=OBSTACLE_COMPID)
            for o in self.world.moving
        }
        sec = cfg.security
        self.require_signing = sec.enabled and sec.require_signing
        self._signing_states = []
        self.verifier: SignatureVerifier | None = None
        if sec.enabled:
            ts0 = signing_timestamp(self.unix_clock())
            for m in (self.mav, *self.obstacle_mavs.values()):
                m.signing.secret_key = sec.signing_key
                m.signing.sign_outgoing = True
                m.signing.link_id = sec.link_id
                m.signing.timestamp = ts0
                self._signing_states.append(m.signing)
            self.verifier = SignatureVerifier(sec.signing_key, self.mav.signing)
        self.accepted_unsigned = 0
        self._fast_lpn = FastSender(self.mav, mavlink2.MAVLink_local_position_ned_message)
        self._fast_aq = FastSender(self.mav, mavlink2.MAVLink_attitude_quaternion_message)
        self._fast_att = FastSender(self.mav, mavlink2.MAVLink_attitude_message)
        self._fast_obstacle_lpn = {
            oid: FastSender(m, mavlink2.MAVLink_local_position_ned_message) for oid, m in self.obstacle_mavs.items()
        }
        self._handlers: dict[str, Callable[[Any], None]] = {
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
        a = cfg.airframe
        sim_params = [
            ("SIM_MASS_KG", a.mass_kg),
            ("SIM_INERTIA", a.inertia_kg_m2),
            ("SIM_F_MAX_N", a.thrust_max_n),
            ("SIM_M_MAX_NM", a.moment_max_nm),
            ("SIM_RATE_TAU_S", a.rate_loop_tau_s),
        ]
        # (name, value); INT32 parameters and the writable ones by name. PX4: read-only, all REAL32.
        self.param_int32: set[str] = set()
        self.param_writable: set[str] = set()
        if self.ardupilot:
            self.param_table: list[tuple[str, float]] = [
                ("GUID_OPTIONS", float(self.autopilot.guid_options)),
                ("GUID_TIMEOUT", self.autopilot.guid_timeout_s),
                *thrust_parameters(True, a.mass_kg, a.gravity_m_s2, a.thrust_max_n, self.thrust_curve_k),
                ("SYSID_THISMAV", float(VEHICLE_SYSID)),
                *sim_params,
            ]
            self.param_int32 = {"GUID_OPTIONS", "SYSID_THISMAV"}
            self.param_writable = {"GUID_OPTIONS", "GUID_TIMEOUT"}
        else:
            self.param_table = [
                ("COM_OF_LOSS_T", cfg.autopilot.offboard_loss_timeout_s),
                *thrust_parameters(False, a.mass_kg, a.gravity_m_s2, a.thrust_max_n, self.thrust_curve_k),
                ("MAV_SYS_ID", float(VEHICLE_SYSID)),
                *sim_params,
            ]

        # time and bookkeeping
        self.tick = 0
        self.mission_start_tick: int | None = None
        self.awaiting_ms: int | None = None
        self.answered = False
        self.last_setpoint_wall: float | None = None
        self.lockstep_timeouts = 0
        self.bad_frames = 0
        self.ignored_messages = 0
        self.stop_requested = False
        self.exit_reason = "running"
        self.truth: TruthLog | None = None
        self._wall0 = 0.0
        self._wall_mission0: float | None = None
        self._wall_end: float | None = None
        self._next_deadline = 0.0
        self._peers: set[tuple[int, int]] = set()
        self._last_sp = Setpoint(0.0, 0.0)
        self._closed = False

    # ----------------------------------------------------------------------------------- lifecycle
    def open(self) -> None:
        self.truth = TruthLog(self.out_dir, self.world.ids, COLUMNS_3D if self.dynamics_3d else ())
        for ep in self.endpoints:
            ep.authenticate_peers = self.require_signing
            ep.open()
        self._wall0 = self.wall()
        self._next_deadline = self._wall0
        log.info(
            "ready: scenario %s, %s dynamics, %s autopilot, link %s%s, %s, seed %d, control %g Hz, physics %g Hz, "
            "signing %s, out %s", self.scenario.name, self.cfg.dynamics, self.cfg.autopilot.profile,
            self.endpoints[0].url,
            "".join(f", gcs {e.url}" for e in self.endpoints[1:]), self.time_mode.describe(), self.seed,
            self.control_rate_hz, self.cfg.timing.physics_rate_hz, self.signing_counters()["signing"],
            self.out_dir,
        )

    def request_stop(self, reason: str = "signal") -> None:
        if not self.stop_requested:
            self.stop_requested = True
            self.exit_reason = reason

    def run(self, max_periods: int | None = None) -> None:
        n = 0
        while not self.stop_requested:
            self.step_period()
            n += 1
            if max_periods is not None and n >= max_periods:
                self.request_stop("max_periods")

    def close(self) -> dict[str, Any]:
        """Flush the truth log, write truth_summary.json, close the endpoints. Idempotent."""
        if self._closed:
            return self.summary()
        self._closed = True
        self._wall_end = self.wall()
        if self.truth is not None:
            if self.mission_start_tick is not None:
                self._truth_row(self._current_setpoint(self.tick * self.dt_s), self.autopilot.armed)
            self.truth.close()
        summary = self.summary()
        write_summary(self.out_dir, summary)
        for ep in self.endpoints:
            ep.close()
        log.info("stopped (%s): mission %.3f s, min clearance %s, collided %s, rejected setpoints %d, "
                 "lockstep timeouts %d, real-time factor %.1f", self.exit_reason, summary["duration_s"],
                 summary["min_clearance_m"], summary["collided"], summary["rejected_setpoints"],
                 summary["lockstep_timeouts"], summary["realtime_factor"])
        return summary

    # ----------------------------------------------------------------------------------- time
    def vehicle_time_s(self) -> float:
        return self.tick * self.dt_s

    def time_boot_ms(self, tick: int | None = None) -> int:
        return int(round((self.tick if tick is None else tick) * self.ms_per_tick))

    def mission_time_s(self, tick: int | None = None) -> float:
        if self.mission_start_tick is None:
            return 0.0
        return ((self.tick if tick is None else tick) - self.mission_start_tick) * self.dt_s

    def stream_live(self, now: float) -> bool:
        t = self.last_setpoint_wall
        return t is not None and now - t < self.cfg.autopilot.offboard_loss_timeout_s

    # ----------------------------------------------------------------------------------- one period
    def step_period(self) -> None:
        ap = self.autopilot
        t_s = self.vehicle_time_s()
        if ap.mission_started:
            ap.update(t_s, self.plant.on_ground)
        self._emit_period()
        self._wait()
        if self.stop_requested:
            return
        if ap.mission_start_pending:
            ap.mission_start_pending = False
            ap.mission_started = True
            self.mission_start_tick = self.tick + self.substeps
            self._wall_mission0 = self.wall()
            # Noise and gusts from mission start on are a function of the seed alone (the handshake's
            # length, which depends on the wall clock, must not shift them).
            self.sensors.reseed(np.random.default_rng(self._seed_children[1]))
            gs = self.cfg.wind.gust_std_n
            self.gust = [gs * v for v in self.wind_rng.standard_normal(2).tolist()]
            log.info("mission start: time_boot_ms %d", self.time_boot_ms(self.mission_start_tick))
            self.tick += self.substeps  # the period in which OFFBOARD was entered stays frozen
        elif ap.mission_started:
            self._integrate_period()
        else:
            self.tick += self.substeps  # before mission start the initial state is held exactly
        self._check_duration()

    def _check_duration(self) -> None:
        if self.duration_s is not None and self.mission_start_tick is not None:
            if self.mission_time_s() >= self.duration_s - 1e-9:
                self.request_stop("duration")

    def _current_setpoint(self, t_s: float) -> Setpoint:
        ap = self.autopilot
        if ap.mode == MODE_OFFBOARD and (not self.ardupilot or (self.dynamics_3d and ap.thrust_is_thrust()
                                                               and not ap.levelling)):
            return ap.offboard_setpoint_at(t_s)
        return self._last_sp

    def _integrate_period(self) -> None:
        if self.dynamics_3d:
            self._integrate_period_3d()
            return
        ap, plant, truth, world = self.autopilot, self.plant, self.truth, self.world
        assert truth is not None
        motors_on = ap.armed
        offboard = ap.mode == MODE_OFFBOARD
        if offboard and self.ardupilot:
            # ArduPilot GUIDED: levelling without setpoints, thrust as a climb rate without GUID_OPTIONS bit 3
            self._last_sp = self._ardupilot_planar_setpoint()
            offboard = False
        if not offboard:
            if ap.mode != MODE_OFFBOARD:
                self._last_sp = ap.hold_or_land_command(plant.state, plant.on_ground)
        w = self.cfg.wind
        fx = w.force_n[0] + self.gust[0]
        fy = w.force_n[1] + self.gust[1]
        delayed = offboard and self.cfg.actuator_delay_s > 0.0
        dt = self.dt_s
        sp = ap.offboard_setpoint_at(self.tick * dt) if offboard else self._last_sp
        mode, armed = ap.mode, ap.armed
        start = self.mission_start_tick
        assert start is not None
        ms_per_tick, f_per_unit = self.ms_per_tick, self.thrust_n_per_unit
        row, clearances, step = truth.row, world.clearances, plant.step
        for _ in range(self.substeps):
            if delayed:
                sp = ap.offboard_setpoint_at(self.tick * dt)
            tick = self.tick
            t_m = (tick - start) * dt
            centers, clear = clearances(plant.x, plant.y, t_m)
            thrust_n = f_per_unit * sp.thrust
            if motors_on:
                thrust_n = plant.clip_thrust(thrust_n)
                moment = plant.moment_nm(sp.pitch_rate_rad_s)
            else:
                thrust_n = moment = 0.0
            row(t_m, tick * ms_per_tick, (plant.x, plant.y, plant.theta, plant.vx, plant.vy, plant.w), thrust_n,
                moment, mode, armed, centers, clear)
            step(dt, sp.thrust * f_per_unit, sp.pitch_rate_rad_s, fx, fy, motors_on)
            self.tick = tick + 1
        self._update_gust()

    def _ardupilot_planar_setpoint(self) -> Setpoint:
        ap, plant, af = self.autopilot, self.plant, self.cfg.airframe
        t_s = self.vehicle_time_s()
        if ap.guided_levelling(t_s):
            f, q_sp = level_planar(self.cfg.autopilot, af, plant.state)
            return Setpoint(min(max(f / af.thrust_max_n, 0.0), 1.0), q_sp)
        sp = ap.offboard_setpoint_at(t_s)
        if ap.thrust_is_thrust():
            return sp
        f = vertical_thrust_n(self.cfg.autopilot, af, climb_rate_demand(sp.thrust), plant.vy, math.cos(plant.theta))
        return Setpoint(min(max(f / af.thrust_max_n, 0.0), 1.0), sp.pitch_rate_rad_s, sp.roll_rate_rad_s,
                        sp.yaw_rate_rad_s)

    # ------------------------------------------------------------------------------- 3D dynamics
    def _state3d(self) -> State3D:
        pl, fr = self.plant, self.frame
        x, y, lat = fr.from_ned(pl.n, pl.e, pl.d)
        roll, pitch, yaw = pl.euler()
        w, qx, qy, qz = pl.q
        # thrust direction −R e_z in NED, then along u, along e, up
        tn, te, td = -2.0 * (qx * qz + w * qy), -2.0 * (qy * qz - w * qx), -(1.0 - 2.0 * (qx * qx + qy * qy))
        return State3D(x=x, y=y, vx=pl.vn * fr.un + pl.ve * fr.ue, vy=-pl.vd, lateral=lat,
                       v_lateral=pl.vn * fr.en + pl.ve * fr.ee, roll=roll, pitch=pitch, yaw=yaw,
                       thrust_dir=(tn * fr.un + te * fr.ue, tn * fr.en + te * fr.ee, -td))

    def _command_for(self, f_n: float) -> float:
        """The normalised command the autopilot's own controllers send for a thrust (nominal airframe)."""
        return command_for_thrust(f_n, self.cfg.airframe.thrust_max_n, self.thrust_curve_k)

    def _own_setpoint_3d(self) -> Setpoint:
        """The setpoint flown in this period when it is not the companion's: HOLD, LAND, or (ArduPilot)
        GUIDED levelling or the climb-rate reading of the thrust."""
        ap, plant, c, af = self.autopilot, self.plant, self.cfg.autopilot, self.cfg.airframe
        s = self._state3d()
        if ap.mode == MODE_OFFBOARD:
            t_s = self.vehicle_time_s()
            if ap.guided_levelling(t_s):
                f, (p, q, r) = level_3d(c, af, s)
                return Setpoint(self._command_for(f), q, p, r)
            sp = ap.offboard_setpoint_at(t_s)
            f = vertical_thrust_n(c, af, climb_rate_demand(sp.thrust), s.vy, s.thrust_dir[2])
            return Setpoint(self._command_for(f), sp.pitch_rate_rad_s, sp.roll_rate_rad_s, sp.yaw_rate_rad_s)
        if ap.mode == MODE_LAND and plant.on_ground:
            return Setpoint(0.0, 0.0)
        if ap._hold_target is None:
            ap._hold_target = (s.x, s.y)
        f, (p, q, r) = hold_3d(c, af, s, ap._hold_target, ap.mode == MODE_LAND, self.cfg.plane.heading_rad)
        return Setpoint(self._command_for(f), q, p, r)

    def _integrate_period_3d(self) -> None:
        ap, plant, truth, world, fr = self.autopilot, self.plant, self.truth, self.world, self.frame
        assert truth is not None
        motors_on = ap.armed
        companion = ap.mode == MODE_OFFBOARD and ap.thrust_is_thrust() and not ap.guided_levelling(
            self.vehicle_time_s())
        if not companion:
            self._last_sp = self._own_setpoint_3d()
        delayed = companion and self.cfg.actuator_delay_s > 0.0
        dt = self.dt_s
        sp = ap.offboard_setpoint_at(self.tick * dt) if companion else self._last_sp
        mode, armed = ap.mode, ap.armed
        start = self.mission_start_tick
        assert start is not None
        w, d3 = self.cfg.wind, self.cfg.dynamics_3d
        fx_plane = w.force_n[0] + self.gust[0]
        fy_plane = w.force_n[1] + self.gust[1]
        heading = self.cfg.plane.heading_rad
        fmax, k = self.plant.p.thrust_max_n, self.thrust_curve_k
        linearise = companion and self.ardupilot
        g = d3.gust
        for _ in range(self.substeps):
            if delayed:
                sp = ap.offboard_setpoint_at(self.tick * dt)
            tick = self.tick
            t_m = (tick - start) * dt
            f_lat = d3.lateral_wind_n
            if g.force_n != 0.0 and g.start_s <= t_m + 1e-12 < g.start_s + g.duration_s:
                f_lat += g.force_n
            f_ext = (fx_plane * fr.un + f_lat * fr.en, fx_plane * fr.ue + f_lat * fr.ee, -fy_plane)
            rates = (sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s)
            u = ardupilot_linearised_command(sp.thrust, k) if linearise else sp.thrust  # ArduPilot's mixer
            thrust_n = thrust_from_command(u, fmax, k) if motors_on else 0.0
            self._truth_row_3d(t_m, tick, rates, thrust_n, motors_on, mode, armed)
            plant.step(dt, thrust_n, rates, f_ext, motors_on)
            self.tick = tick + 1
        self._update_gust()

    def _truth_row_3d(self, t_m: float, tick: int, rates: tuple[float, float, float], thrust_n: float,
                      motors_on: bool, mode: str, armed: bool) -> None:
        plant = self.plant
        state, lat, (roll, pitch, yaw) = plant.plane_state(self.frame)
        centers, clear = self.world.clearances(state[0], state[1], t_m)
        moment = plant.moments_nm(rates, motors_on)[1] if motors_on else 0.0
        herr = wrap_pi(yaw - self.cfg.plane.heading_rad)
        if abs(lat) > self.max_abs_lateral_m:
            self.max_abs_lateral_m = abs(lat)
        if abs(roll) > self.max_abs_roll_rad:
            self.max_abs_roll_rad = abs(roll)
        if abs(herr) > self.max_abs_heading_error_rad:
            self.max_abs_heading_error_rad = abs(herr)
        assert self.truth is not None
        self.truth.row(t_m, tick * self.ms_per_tick, state, thrust_n, moment, mode, armed, centers, clear,
                       (plant.n, plant.e, plant.d, lat, roll, pitch, yaw, herr))

    def _truth_row(self, sp: Setpoint, motors_on: bool) -> None:
        if self.dynamics_3d:
            rates = (sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s)
            f = thrust_from_command(sp.thrust, self.plant.p.thrust_max_n, self.thrust_curve_k) if motors_on else 0.0
            self._truth_row_3d(self.mission_time_s(), self.tick, rates, f, motors_on, self.autopilot.mode,
                               self.autopilot.armed)
            return
        plant = self.plant
        t_m = self.mission_time_s()
        centers, clear = self.world.clearances(plant.x, plant.y, t_m)
        thrust_n = plant.clip_thrust(sp.thrust * self.thrust_n_per_unit) if motors_on else 0.0
        assert self.truth is not None
        self.truth.row(t_m, self.tick * self.ms_per_tick, plant.state, thrust_n,
                       plant.moment_nm(sp.pitch_rate_rad_s, motors_on), self.autopilot.mode,
                       self.autopilot.armed, centers, clear)

    def _update_gust(self) -> None:
        w = self.cfg.wind
        if w.gust_std_n <= 0.0:
            return
        a = math.exp(-self.period_s / w.gust_tau_s)
        b = w.gust_std_n * math.sqrt(1.0 - a * a)
        n = self.wind_rng.standard_normal(2).tolist()
        self.gust = [a * self.gust[0] + b * n[0], a * self.gust[1] + b * n[1]]

    # ----------------------------------------------------------------------------------- telemetry
    def _send_heartbeat(self) -> None:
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
        bits = _SENSORS | PREARM_CHECK_BIT
        self.mav.sys_status_send(bits, bits, bits, 0, 12600, -1, -1, 0, 0, 0, 0, 0, 0)

    def _send_home(self) -> None:
        x, y = self.scenario.initial_state[0], self.scenario.initial_state[1]
        n, e, d = self.frame.to_ned(x, y) if (self.dynamics_3d or self._planar_heading) else frames.position_to_ned(x, y)
        self.mav.home_position_send(0, 0, 0, n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    int(self.vehicle_time_s() * 1e6))

    def _send_autopilot_version(self) -> None:
        self.mav.autopilot_version_send(_CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 0,
                                        [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5349_4D56_4548_0001)

    def _send_by_id(self, msg_id: int) -> bool:
        if msg_id == MSG_HEARTBEAT:
            self._send_heartbeat()
        elif msg_id == MSG_SYS_STATUS:
            self._send_sys_status()
        elif msg_id == MSG_EXTENDED_SYS_STATE:
            self.mav.extended_sys_state_send(0, self._landed_state())
        elif msg_id == MSG_HOME_POSITION:
            self._send_home()
        elif msg_id == MSG_AUTOPILOT_VERSION:
            self._send_autopilot_version()
        elif msg_id in (MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED):
            self._send_vehicle_stream(msg_id, self.time_boot_ms(), self._measure())
        else:
            return False
        return True

    def _measure(self) -> tuple[float, ...]:
        pl = self.plant
        if not self.dynamics_3d:
            return self.sensors.measure(pl.state)
        roll, pitch, yaw = pl.euler()
        return self.sensors.measure((pl.n, pl.e, pl.d, pl.vn, pl.ve, pl.vd, roll, pitch, yaw, pl.wx, pl.wy, pl.wz))

    def _send_vehicle_stream(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        if self.dynamics_3d:
            self._send_vehicle_stream_3d(msg_id, t_ms, meas)
            return
        x, y, vx, vy, th, w = meas
        if self._planar_heading:  # the plane at a heading: the planar vehicle yawed to it, in the plane
            fr = self.frame
            if msg_id == MSG_LOCAL_POSITION_NED:
                self._fast_lpn.send(t_ms, *fr.to_ned(x, y), *fr.velocity_to_ned(vx, vy))
                return
            pitch, q, yaw = frames.theta_to_pitch(th), frames.theta_rate_to_pitchspeed(w), fr.heading_rad
            if msg_id == MSG_ATTITUDE_QUATERNION:
                self._fast_aq.send(t_ms, *quat_from_euler(0.0, pitch, yaw), 0.0, q, 0.0, _ZERO_Q)
            else:
                self._fast_att.send(t_ms, 0.0, pitch, yaw, 0.0, q, 0.0)
            return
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

    def _send_vehicle_stream_3d(self, msg_id: int, t_ms: int, meas: tuple[float, ...]) -> None:
        n, e, d, vn, ve, vd, roll, pitch, yaw, p, q, r = meas
        if msg_id == MSG_LOCAL_POSITION_NED:
            self._fast_lpn.send(t_ms, n, e, d, vn, ve, vd)
            return
        yaw = wrap_pi(yaw)
        if msg_id == MSG_ATTITUDE_QUATERNION:  # the quaternion of the (noisy) Euler angles sent in ATTITUDE
            self._fast_aq.send(t_ms, *quat_from_euler(roll, pitch, yaw), p, q, r, _ZERO_Q)
        else:
            self._fast_att.send(t_ms, roll, pitch, yaw, p, q, r)

    def _emit_period(self) -> None:
        ap = self.autopilot
        if self._signing_states:
            # The spec's rule: a signing timestamp never falls behind the wall clock (it runs ahead only
            # while more than 100 000 frames a second are sent); +1 per frame is pymavlink's and fastpack's.
            now_ts = signing_timestamp(self.unix_clock())
            for st in self._signing_states:
                if st.timestamp < now_ts:
                    st.timestamp = now_ts
        k = self.tick // self.substeps
        t_ms = self.time_boot_ms()
        hb = k % self.heartbeat_every == 0
        self._drain_notices()
        if hb or ap.changed:
            self._send_heartbeat()
        if hb:
            for o in self.world.moving:
                self.obstacle_mavs[o.id].heartbeat_send(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0,
                                                        MAV_STATE_ACTIVE, 3)
        iv = self.intervals
        for msg_id in (MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE, MSG_HOME_POSITION):
            e = iv[msg_id]
            if e > 0 and k % e == 0:
                self._send_by_id(msg_id)
        e_pos, e_aq, e_att = iv[MSG_LOCAL_POSITION_NED], iv[MSG_ATTITUDE_QUATERNION], iv[MSG_ATTITUDE]
        send_pos = e_pos > 0 and k % e_pos == 0 and not self.inject.mute_position
        send_aq = e_aq > 0 and k % e_aq == 0 and not self.inject.mute_attitude
        send_att = e_att > 0 and k % e_att == 0 and not self.inject.mute_attitude
        if self.world.moving and k % self.obstacle_every == 0:
            frozen = not ap.mission_started or self.mission_start_tick is None or self.tick < self.mission_start_tick
            t_m = self.mission_time_s() if not frozen else 0.0
            for o in self.world.moving:
                cx, cy = self.world.center(o, t_m)
                vx, vy = self.world.velocity(o, t_m, frozen)
                if self.dynamics_3d or self._planar_heading:
                    n, e, d = self.frame.to_ned(cx, cy)
                    vn, ve, vd = self.frame.velocity_to_ned(vx, vy)
                else:
                    n, e, d = frames.position_to_ned(cx, cy)
                    vn, ve, vd = frames.velocity_to_ned(vx, vy)
                self._fast_obstacle_lpn[o.id].send(t_ms, n, e, d, vn, ve, vd)
        if send_pos or send_aq or send_att:
            meas = self._measure()
            if send_pos:
                self._send_vehicle_stream(MSG_LOCAL_POSITION_NED, t_ms, meas)
            if send_aq:
                self._send_vehicle_stream(MSG_ATTITUDE_QUATERNION, t_ms, meas)
            if send_att:
                self._send_vehicle_stream(MSG_ATTITUDE, t_ms, meas)
        if send_att:
            self.awaiting_ms = t_ms
            self.answered = False
        else:
            self.awaiting_ms = None
        self._flush()

    def _drain_notices(self) -> None:
        ap = self.autopilot
        for sev, text in ap.outbox:
            self.mav.statustext_send(sev, text.encode("ascii", "replace"))
        ap.outbox.clear()

    def _flush(self) -> None:
        parts = self._batch.parts
        if not parts:
            return
        data = b"".join(parts)
        parts.clear()
        s = self.inject.silence_after_s
        if s is not None and self.wall() - self._wall0 >= s:
            return
        for ep in self.endpoints:
            ep.write(data)

    # ----------------------------------------------------------------------------------- waiting
    def _wait(self) -> None:
        now = self.wall()
        if self.time_mode.lockstep and self.awaiting_ms is not None and self.stream_live(now):
            t_end = now + self.cfg.timing.lockstep_timeout_s
            # Spin briefly first: waking a blocked process costs ~80 us on this machine class, far more
            # than a fast client needs to answer. Then block in select() until the timeout.
            spin_end = now + self.cfg.timing.lockstep_spin_s
            while not self.answered and now < spin_end and not self.stop_requested:
                self._drain_endpoints()
                if not self.answered:
                    os.sched_yield()  # on a busy machine the client may need this very core
                now = self.wall()
            while not self.answered and not self.stop_requested:
                remaining = t_end - now
                if remaining <= 0.0:
                    self.lockstep_timeouts += 1
                    if self.lockstep_timeouts <= 5 or self.lockstep_timeouts % 100 == 0:
                        log.warning("lockstep: no setpoint for time_boot_ms %d within %.3f s (%d timeouts)",
                                    self.awaiting_ms, self.cfg.timing.lockstep_timeout_s, self.lockstep_timeouts)
                    break
                self._poll(remaining)
                now = self.wall()
            self._next_deadline = now
            return
        self._next_deadline += self.period_s / self.time_mode.speedup
        if now - self._next_deadline > 0.2:  # far behind: do not try to catch up in a burst
            self._next_deadline = now
        while not self.stop_requested:
            remaining = self._next_deadline - now
            if remaining <= 0.0:
                self._poll(0.0)
                return
            self._poll(remaining)
            now = self.wall()

    def _poll(self, timeout_s: float) -> None:
        fds = [ep.fd for ep in self.endpoints]
        try:
            ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))
            return
        if not ready:
            return
        for ep in self.endpoints:
            if ep.fd in ready:
                for msg in ep.recv_all():
                    self._dispatch(msg)
        self._after_inbound()

    def _drain_endpoints(self) -> None:
        """Non-blocking: handle whatever is waiting on every endpoint."""
        got = False
        for ep in self.endpoints:
            for msg in ep.recv_all():
                got = True
                self._dispatch(msg)
        if got:
            self._after_inbound()

    def _after_inbound(self) -> None:
        if self.autopilot.changed:
            self._drain_notices()
            self._send_heartbeat()
        else:
            self._drain_notices()
        self._flush()

    # ----------------------------------------------------------------------------------- inbound
    def _dispatch(self, msg: Any) -> None:
        if msg is None:
            self.bad_frames += 1
            return
        try:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.bad_frames += 1
                return
            if self.verifier is not None and not self._signature_accepted(msg):
                return
            src, comp = msg.get_srcSystem(), msg.get_srcComponent()
            if src == VEHICLE_SYSID and comp == VEHICLE_COMPID:
                return  # our own frames echoed back (e.g. by a router)
            h = self._handlers.get(mtype)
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

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, VEHICLE_SYSID):
            return False
        return target_component is None or target_component in (0, VEHICLE_COMPID)

    def _on_heartbeat(self, msg: Any) -> None:
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        if key not in self._peers:
            self._peers.add(key)
            log.info("heard system %d component %d (type %d)", key[0], key[1], msg.type)

    def _on_setpoint(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        ok = self.autopilot.setpoint(self.vehicle_time_s(), float(msg.body_roll_rate), float(msg.body_pitch_rate),
                                     float(msg.body_yaw_rate), float(msg.thrust), int(msg.type_mask))
        if ok:
            self.last_setpoint_wall = self.wall()
            if self.awaiting_ms is not None and msg.time_boot_ms == self.awaiting_ms:
                self.answered = True

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _on_command_long(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, msg.command, self._command(msg.command, params, msg))

    def _on_command_int(self, msg: Any) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            self.ignored_messages += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._ack(msg, msg.command, self._command(msg.command, params, msg))

    def _command(self, command: int, p: tuple[float, ...], msg: Any) -> int:
        ap = self.autopilot
        t_s = self.vehicle_time_s()
        if command == CMD_ARM_DISARM:
            if not math.isfinite(p[0]):
                return RESULT_DENIED
            return ap.command_arm(p[0] >= 0.5, _p(p[1]) == FORCE_DISARM_MAGIC, t_s,
                                  self.plant.on_ground or not ap.mission_started)
        if command == CMD_DO_SET_MODE:
            base = int(_p(p[0]))
            if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ap.say(2, "Mode change denied: custom mode flag not set")
                return RESULT_DENIED
            if self.ardupilot:
                return ap.command_mode_ardupilot(int(_p(p[1], -1)), t_s)
            return ap.command_mode(mode_from_px4(int(_p(p[1])), int(_p(p[2]))), t_s)
        if command == CMD_NAV_LAND:
            return ap.command_land(t_s)
        if command == CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(_p(p[0], -1)), _p(p[1], 0.0))
        if command == CMD_GET_MESSAGE_INTERVAL:
            mid = int(_p(p[0], -1))
            if mid not in self.intervals:
                return RESULT_UNSUPPORTED
            e = self.intervals[mid]
            self.mav.message_interval_send(mid, int(round(e * self.period_s * 1e6)) if e > 0 else -1)
            return RESULT_ACCEPTED
        if command == CMD_REQUEST_MESSAGE:
            return RESULT_ACCEPTED if self._send_by_id(int(_p(p[0], -1))) else RESULT_UNSUPPORTED
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_autopilot_version()
            return RESULT_ACCEPTED
        log.info("command %d from %d/%d: unsupported", command, msg.get_srcSystem(), msg.get_srcComponent())
        return RESULT_UNSUPPORTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self.intervals:
            return RESULT_UNSUPPORTED
        if interval_us < 0:
            every = 0
        elif interval_us == 0:
            every = self.default_intervals[msg_id]
        else:
            every = max(1, int(round(interval_us * 1e-6 / self.period_s)))
        if every != self.intervals[msg_id]:
            log.info("message %d interval: every %d period(s)%s", msg_id, every, " (off)" if every == 0 else "")
        self.intervals[msg_id] = every
        return RESULT_ACCEPTED

    def _on_set_mode(self, msg: Any) -> None:
        if msg.target_system != VEHICLE_SYSID:
            self.ignored_messages += 1
            return
        if not msg.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.autopilot.say(2, "Mode change denied: custom mode flag not set")
            result = RESULT_DENIED
        elif self.ardupilot:
            result = self.autopilot.command_mode_ardupilot(int(msg.custom_mode), self.vehicle_time_s())
        else:
            result = self.autopilot.command_mode(mode_from_custom(int(msg.custom_mode)), self.vehicle_time_s())
        self._ack(msg, CMD_DO_SET_MODE, result)

    def _param_value(self, index: int) -> None:
        name, value = self.param_table[index]
        ptype = MAV_PARAM_TYPE_INT32 if name in self.param_int32 else MAV_PARAM_TYPE_REAL32
        self.mav.param_value_send(name.encode(), value, ptype, len(self.param_table), index)

    def _on_param_list(self, msg: Any) -> None:
        if self._for_us(msg.target_system):
            for i in range(len(self.param_table)):
                self._param_value(i)

    def _param_index(self, name: Any, index: int) -> int | None:
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = str(name).rstrip("\x00")
        if 0 <= index < len(self.param_table) and not name:
            return index
        for i, (n, _) in enumerate(self.param_table):
            if n == name:
                return i
        if 0 <= index < len(self.param_table):
            return index
        return None

    def _on_param_read(self, msg: Any) -> None:
        if self._for_us(msg.target_system):
            i = self._param_index(msg.param_id, msg.param_index)
            if i is not None:
                self._param_value(i)

    def _on_param_set(self, msg: Any) -> None:
        if self._for_us(msg.target_system):
            i = self._param_index(msg.param_id, -1)
            if i is not None:
                name = self.param_table[i][0]
                if name in self.param_writable:
                    self._param_set(i, name, float(msg.param_value))
                else:
                    log.info("PARAM_SET %s refused: parameter is read-only", name)
                self._param_value(i)  # the unchanged value tells the sender it did not take

    def _param_set(self, i: int, name: str, value: float) -> None:
        """ArduPilot's GUID_OPTIONS (an integer bitmask, sent as a float holding it) and GUID_TIMEOUT (s)."""
        ap = self.autopilot
        if name == "GUID_OPTIONS":
            if not (math.isfinite(value) and value == int(value) and 0 <= value <= 2**24):
                log.warning("PARAM_SET GUID_OPTIONS = %r refused: not an integer in [0, 2^24]", value)
                return
            ap.guid_options = int(value)
        elif name == "GUID_TIMEOUT":
            if not (math.isfinite(value) and 0.0 < value <= 60.0):
                log.warning("PARAM_SET GUID_TIMEOUT = %r refused: not in (0, 60] s", value)
                return
            ap.guid_timeout_s = value
        log.info("PARAM_SET %s = %g", name, value)
        self.param_table[i] = (name, float(value))

    def _on_timesync(self, msg: Any) -> None:
        if msg.tc1 == 0:
            # tc1 = 0 would read as a request: at boot the vehicle clock is 0, so never send less than 1 ns
            self.mav.timesync_send(max(1, int(self.vehicle_time_s() * 1e9)), msg.ts1)

    def _on_mission_request_list(self, msg: Any) -> None:
        if self._for_us(msg.target_system):
            self.mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                        getattr(msg, "mission_type", 0))

    # ----------------------------------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        ap = self.autopilot
        truth = self.truth
        started = self.mission_start_tick is not None
        duration = self.mission_time_s() if started else 0.0
        wall_end = self._wall_end if self._wall_end is not None else self.wall()
        if started and self._wall_mission0 is not None:
            wall = wall_end - self._wall_mission0
            sim = duration
        else:
            wall = wall_end - self._wall0
            sim = self.vehicle_time_s()
        rtf = sim / wall if wall > 0 else 0.0

        def fin(v: float) -> float | None:
            return None if not math.isfinite(v) else v

        by_obs = {}
        min_c = None
        if truth is not None and truth.rows > 0:
            by_obs = {oid: fin(v) for oid, v in zip(truth.ids, truth.min_by_obstacle)}
            min_c = fin(truth.min_clearance)
        collided = (min_c is not None and min_c < 0.0) or self.plant.ground_impacts > 0
        return {
            "min_clearance_m": min_c,
            "min_clearance_by_obstacle_m": by_obs,
            "collided": bool(collided),
            "duration_s": duration,
            "mode_changes": ap.mode_changes,
            "failsafes": ap.failsafes,
            "rejected_setpoints": ap.rejected_setpoints,
            "lockstep_timeouts": self.lockstep_timeouts,
            "seed": self.seed,
            "mission_start_time_boot_ms": self.time_boot_ms(self.mission_start_tick) if started else None,
            "realtime_factor": rtf,
            # beyond the contract's keys
            "accepted_setpoints": ap.accepted_setpoints,
            "bad_frames": self.bad_frames,
            "ground_impacts": self.plant.ground_impacts,
            "max_ground_impact_speed_m_s": self.plant.max_impact_speed_m_s,
            "scenario": self.scenario.name,
            "time_mode": "lockstep" if self.time_mode.lockstep else "paced",
            "speedup": self.time_mode.speedup,
            "truth_rows": truth.rows if truth is not None else 0,
            "final_mode": ap.mode,
            "final_armed": ap.armed,
            "exit_reason": self.exit_reason,
            "dynamics": self.cfg.dynamics,
            "autopilot": self.cfg.autopilot.profile,
            **({"max_abs_lateral_m": self.max_abs_lateral_m, "max_abs_roll_rad": self.max_abs_roll_rad,
                "max_abs_heading_error_rad": self.max_abs_heading_error_rad} if self.dynamics_3d else {}),
            # MAVLink 2 signing (security.*): inbound frames refused by class, all 0 without a key
            **self.signing_counters(),
        }

    def signing_counters(self) -> dict[str, Any]:
        c = self.verifier.counts if self.verifier is not None else {}
        return {
            "signing": "required" if self.require_signing else ("signing" if self.verifier else "off"),
            "rejected_unsigned": c.get(VERDICT_UNSIGNED, 0) if self.require_signing else 0,
            "rejected_bad_signature": c.get("bad_signature", 0),
            "rejected_replay": c.get("replay", 0),
            "accepted_signed": c.get(VERDICT_OK, 0),
            "accepted_unsigned": self.accepted_unsigned,
        }
