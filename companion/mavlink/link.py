"""The link owner: one pymavlink connection, one reader that dispatches by message type.

Single-threaded by design: the runtime calls :meth:`Link.poll` (select on the connection's fd with a
timeout, then read and dispatch everything that is there) and sends from the same thread. It never uses
``recv_match(type=...)``, which silently drops every message it skips.

Acceptance rules (mavlink.md, "Who is who"):
- telemetry, heartbeats, acks and status text only from the configured target (sysid, compid);
- LOCAL_POSITION_NED and HEARTBEAT of a moving obstacle only from its configured sysid with compid 196;
- anything else is counted (``rejected_source``) and ignored; frames that fail to decode are counted
  (``bad_frames``); decoded messages with non-finite fields are counted (``rejected_invalid``) and dropped.

MAVLink 2 signing (mavlink.md, "Security"), when a key is configured: everything sent is signed; with
``require_signing`` unsigned, badly signed and replayed frames (old timestamps) are refused and counted
(``rejected_unsigned`` is their total, ``signing_refused`` splits it by class), else unsigned frames are
accepted; a badly signed or replayed frame is refused either way. Signatures are checked before timestamps
(the reference C library's order): pymavlink 2.4 records a frame's timestamp before it checks the
signature, so one forged frame with a high timestamp would shut the vehicle's genuine stream out.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

os.environ["MAVLINK20"] = "1"  # before mavutil is imported: MAVLink 2 only

from pymavlink import mavutil  # noqa: E402

from companion.mavlink.frames import Plane, plane_attitude_from_euler, plane_position_from_ned  # noqa: E402
from companion.mavlink.telemetry import (  # noqa: E402
    AttitudeSample,
    PositionSample,
    VehicleHeartbeat,
    px4_main_mode,
    px4_sub_mode,
)

log = logging.getLogger(__name__)

MAV = mavutil.mavlink
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_OBSTACLE_AVOIDANCE = 196
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE = 128
ATTITUDE_TARGET_TYPEMASK_BODY_RATES_IGNORE = 1 | 2 | 4  # roll, pitch and yaw rate ignored
MSG_ID_ATTITUDE = MAV.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_LOCAL_POSITION_NED = MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED

_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
_NEW_STREAM_WINDOW = 6_000_000  # signing: a new stream may start at most 1 min (10 us units) behind us
# Message ids the companion never reads: skipped undecoded when they come one per datagram, unsigned.
_SKIP_MSG_IDS = frozenset({MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION})


def _drop_unread_frames(data: bytes) -> tuple[bytes, int]:
    """Cut the unsigned MAVLink 2 frames of a type nobody reads (``_SKIP_MSG_IDS``) out of a datagram, before
    decoding. Returns (the rest, how many were cut); a datagram that is not a clean run of unsigned v2 frames
    is returned whole, for the parser to judge."""
    i, n, keep, skipped = 0, len(data), [], 0
    while i < n:
        if n - i < 12 or data[i] != 0xFD or data[i + 2] != 0:
            return data, 0
        end = i + data[i + 1] + 12
        if end > n:
            return data, 0
        if (data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16) in _SKIP_MSG_IDS:
            skipped += 1
        else:
            keep.append(data[i:end])
        i = end
    return (b"".join(keep), skipped) if skipped else (data, 0)


# Linux: kernel receive timestamps (struct timespec) on a UDP socket. Python's socket module does not name it.
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")


def now_ns() -> int:
    """The clock of ``arrival_ns``: CLOCK_REALTIME in ns (the kernel's receive timestamps use it)."""
    return time.time_ns()


class TelemetryHandler(Protocol):
    """What the link calls for each accepted message.

    ``arrival_ns`` (:func:`now_ns` clock) is when the datagram carrying the message reached the socket:
    the kernel's receive timestamp on UDP (so the time it waited in the socket buffer while the loop did
    other work counts), else the time the loop read it.
    """

    def on_heartbeat(self, hb: VehicleHeartbeat, wall_s: float) -> None: ...
    def on_position(self, sample: PositionSample, wall_s: float) -> None: ...
    def on_attitude(self, sample: AttitudeSample, wall_s: float, arrival_ns: int) -> None: ...
    def on_obstacle(self, sysid: int, sample: PositionSample, wall_s: float) -> None: ...
    def on_command_ack(self, command: int, result: int) -> None: ...
    def on_statustext(self, severity: int, text: str) -> None: ...
    # optional: ``on_param_value(name: str, value: float, param_type: int)`` for PARAM_VALUE from the target,
    # ``on_timesync(tc1_ns: int, ts1_ns: int)`` for TIMESYNC answers (tc1 != 0) from the target


@dataclass
class LinkCounters:
    received: int = 0
    accepted: int = 0
    rejected_source: int = 0
    rejected_invalid: int = 0
    bad_frames: int = 0
    rejected_unsigned: int = 0  # every frame refused by signing (the sum of signing_refused)
    ignored_type: int = 0
    sent: int = 0
    by_type: dict[str, int] = field(default_factory=dict)
    signing_refused: dict[str, int] = field(
        default_factory=lambda: {"unsigned": 0, "bad_signature": 0, "replay": 0}
    )

    def as_dict(self) -> dict:
        return {
            "received": self.received,
            "accepted": self.accepted,
            "rejected_source": self.rejected_source,
            "rejected_invalid": self.rejected_invalid,
            "bad_frames": self.bad_frames,
            "rejected_unsigned": self.rejected_unsigned,
            "signing_refused": dict(self.signing_refused),
            "ignored_type": self.ignored_type,
            "sent": self.sent,
        }


@dataclass(frozen=True)
class LinkConfig:
    connect: str
    source_system: int
    source_component: int
    target_system: int
    target_component: int
    obstacle_sysids: tuple[int, ...] = ()
    heartbeat_rate_hz: float = 1.0
    spin_s: float = 0.0  # busy-poll this long before sleeping in select (UDP): trades a core for latency
    signing_key: bytes | None = None  # 32-byte MAVLink 2 secret key; None: no signing
    signing_link_id: int = 0
    require_signing: bool = True  # with a key: refuse unsigned frames
    plane_heading_rad: float = 0.0  # where the paper's plane lies in NED (companion/mavlink/frames.py)
    plane_offset_m: float = 0.0


def _finite(*values: float) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


class Link:
    """Owns one pymavlink connection. Nothing is opened in the constructor: call :meth:`open`."""

    def __init__(
        self,
        config: LinkConfig,
        handler: TelemetryHandler,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.handler = handler
        self.clock = wall_clock
        self.counters = LinkCounters()
        self.conn = None
        self._next_heartbeat_s = 0.0
        self._obstacles = frozenset(config.obstacle_sysids)
        self._target = (config.target_system, config.target_component)
        self.heard_target = False
        self._udp = False
        self._signed = False
        self._refused_signed: str | None = None
        self._require_signed = False
        self._plane = Plane(config.plane_heading_rad, config.plane_offset_m)
        self._on_param_value = getattr(handler, "on_param_value", None)
        self._on_timesync = getattr(handler, "on_timesync", None)

    # -- lifetime ---------------------------------------------------------------------------------------
    def open(self) -> None:
        self.conn = mavutil.mavlink_connection(
            self.config.connect,
            source_system=self.config.source_system,
            source_component=self.config.source_component,
            dialect="common",
            autoreconnect=False,
        )
        self.mav = self.conn.mav
        key = self.config.signing_key
        self._signed = key is not None
        self._require_signed = self._signed and self.config.require_signing
        if key is not None:
            if len(key) != 32:
                raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
            self.conn.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=self._allow_unsigned,
                link_id=self.config.signing_link_id,
            )
            self.mav.check_signature = self._check_signature  # pymavlink's decode calls it by attribute
        self._udp = isinstance(self.conn, mavutil.mavudp) and hasattr(self.mav, "buf_len")
        self._kernel_ts = False
        if self._udp and sys.platform.startswith("linux"):
            try:
                self.conn.port.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._kernel_ts = True
            except OSError:
                self._kernel_ts = False

    # -- signing ----------------------------------------------------------------------------------------
    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's hook for a signed frame: the signature first, then the stream's timestamp."""
        signing = self.mav.signing
        sig = bytes(msgbuf[-13:])
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != sig[7:]:
            self._refused_signed = "bad_signature"
            return False
        timestamp = int.from_bytes(sig[1:7], "little")
        stream = (sig[0], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is None:
            if timestamp + _NEW_STREAM_WINDOW < signing.timestamp:  # a new stream more than 1 min old
                self._refused_signed = "replay"
                return False
        elif timestamp <= last:
            self._refused_signed = "replay"
            return False
        signing.stream_timestamps[stream] = timestamp
        if timestamp > signing.timestamp:
            signing.timestamp = timestamp
        return True

    def _allow_unsigned(self, _mav, _msg_id: int) -> bool:
        """pymavlink calls this for an unsigned frame, and for a signed one that failed the check."""
        refused = self._refused_signed
        if refused is not None:
            self._refused_signed = None
            self.counters.signing_refused[refused] += 1
            return False  # a forged or replayed signature is never accepted, required or not
        if self.config.require_signing:
            self.counters.signing_refused["unsigned"] += 1
            return False
        return True

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None

    def __enter__(self) -> "Link":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading ----------------------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for data, then read and dispatch every message that is there."""
        self.heartbeat_if_due()
        conn = self.conn
        if self._udp and self.config.spin_s > 0.0:
            end = time.perf_counter() + min(self.config.spin_s, timeout_s)
            while True:
                n = self._poll_datagrams()
                if n:
                    return n
                now = time.perf_counter()
                if now >= end:
                    break
            timeout_s = max(0.0, timeout_s - self.config.spin_s)
        if not conn.select(timeout_s):
            return 0
        if self._udp:
            return self._poll_datagrams()
        n = 0
        while True:
            arrival_ns = time.time_ns()
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # a decoder error must never take the loop down
                self.counters.bad_frames += 1
                log.debug("undecodable frame: %s", exc)
                continue
            if msg is None:
                break
            n += 1
            self._dispatch(msg, arrival_ns)
        return n

    def _poll_datagrams(self) -> int:
        """UDP: parse each datagram on its own. A MAVLink frame never spans datagrams, so bytes left over
        at a datagram's end are a broken frame: counted and discarded, so that they cannot swallow the
        start of the next, good datagram (pymavlink's stream parser would carry them over)."""
        conn, mav = self.conn, self.mav
        sock = conn.port
        n = 0
        while True:
            try:
                data, anc, _flags, addr = sock.recvmsg(65535, 64)
            except (BlockingIOError, InterruptedError):
                return n
            except ConnectionRefusedError:
                continue
            arrival_ns = 0
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    arrival_ns = sec * 1_000_000_000 + nsec
            if not arrival_ns:
                arrival_ns = time.time_ns()
            # What mavudp.recv() does: remember the peer so that we can answer it. With signing required only
            # a peer that sent an authenticated frame: else every spoofed source address would get a copy of
            # all we send (udpin answers every peer it heard), a flood of them multiplying our sends.
            authenticated = not self._require_signed
            if authenticated:
                self._remember_peer(addr)
            if not data:
                continue
            # Unsigned MAVLink 2 frames of a type nobody reads are counted and cut out without decoding them
            # (ATTITUDE_QUATERNION arrives every period, in the datagram with ATTITUDE).
            if not self._signed:
                data, skipped = _drop_unread_frames(data)
                if skipped:
                    self.counters.received += skipped
                    self.counters.ignored_type += skipped
                    if not data:
                        continue
            try:
                msgs = mav.parse_buffer(data) or ()
            except Exception as exc:  # a decoder error must never take the loop down
                self.counters.bad_frames += 1
                log.debug("undecodable datagram: %s", exc)
                msgs = ()
            if mav.buf_len() > 0:
                self.counters.bad_frames += 1
                mav.buf = bytearray()
                mav.buf_index = 0
                mav.expected_length = MAV.HEADER_LEN_V1 + 2
            if not authenticated and any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN") for m in msgs):
                self._remember_peer(addr)
            for msg in msgs:
                n += 1
                self._dispatch(msg, arrival_ns)

    def _remember_peer(self, addr) -> None:
        conn = self.conn
        if conn.udp_server:
            conn.clients.add(addr)
            conn.clients_last_alive[addr] = time.time()
        elif conn.broadcast:
            conn.last_address = addr

    def _dispatch(self, msg, arrival_ns: int) -> None:
        c = self.counters
        c.received += 1
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            if "signature" in str(getattr(msg, "reason", "")):
                c.rejected_unsigned += 1
            else:
                c.bad_frames += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == self._target:
            self.heard_target = True
            if mtype == "ATTITUDE":
                sample = self._attitude(msg)
                if sample is None:
                    return
                c.accepted += 1
                self.handler.on_attitude(sample, self.clock(), arrival_ns)
            elif mtype == "LOCAL_POSITION_NED":
                sample = self._position(msg)
                if sample is None:
                    return
                c.accepted += 1
                self.handler.on_position(sample, self.clock())
            elif mtype == "HEARTBEAT":
                c.accepted += 1
                cm = int(msg.custom_mode)
                self.handler.on_heartbeat(
                    VehicleHeartbeat(
                        base_mode=int(msg.base_mode),
                        custom_mode=cm,
                        system_status=int(msg.system_status),
                        armed=bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED),
                        main_mode=px4_main_mode(cm),
                        sub_mode=px4_sub_mode(cm),
                        autopilot=int(msg.autopilot),
                        vehicle_type=int(msg.type),
                    ),
                    self.clock(),
                )
            elif mtype == "COMMAND_ACK":
                # Only acks addressed to us (or broadcast): another client's ack is not ours.
                ts = getattr(msg, "target_system", 0)
                tc = getattr(msg, "target_component", 0)
                if ts not in (0, self.config.source_system) or tc not in (0, self.config.source_component):
                    c.rejected_source += 1
                    return
                c.accepted += 1
                self.handler.on_command_ack(int(msg.command), int(msg.result))
            elif mtype == "TIMESYNC" and self._on_timesync is not None and int(msg.tc1) != 0:
                c.accepted += 1
                self._on_timesync(int(msg.tc1), int(msg.ts1))
            elif mtype == "PARAM_VALUE" and self._on_param_value is not None:
                name = msg.param_id
                if isinstance(name, bytes):
                    name = name.decode("ascii", "replace")
                value = float(msg.param_value)
                if not math.isfinite(value):
                    c.rejected_invalid += 1
                    return
                c.accepted += 1
                self._on_param_value(str(name).rstrip("\x00"), value, int(msg.param_type))
            elif mtype == "STATUSTEXT":
                c.accepted += 1
                text = msg.text
                if isinstance(text, bytes):
                    text = text.decode("utf-8", "replace")
                self.handler.on_statustext(int(msg.severity), str(text).rstrip("\x00"))
            else:
                c.ignored_type += 1
            return
        if src[0] in self._obstacles and src[1] == MAV_COMP_ID_OBSTACLE_AVOIDANCE:
            if mtype == "LOCAL_POSITION_NED":
                sample = self._position(msg)
                if sample is None:
                    return
                c.accepted += 1
                self.handler.on_obstacle(src[0], sample, self.clock())
            else:
                c.ignored_type += 1
            return
        c.rejected_source += 1

    def _position(self, msg) -> PositionSample | None:
        n, e, d = float(msg.x), float(msg.y), float(msg.z)
        vn, ve, vd = float(msg.vx), float(msg.vy), float(msg.vz)
        if not _finite(n, e, d, vn, ve, vd):
            self.counters.rejected_invalid += 1
            return None
        p = plane_position_from_ned(self._plane, n, e, d, vn, ve, vd)
        return PositionSample(int(msg.time_boot_ms), p.x_m, p.y_m, p.vx_m_s, p.vy_m_s, p.lateral_m, p.lateral_rate_m_s)

    def _attitude(self, msg) -> AttitudeSample | None:
        roll, pitch, yaw = float(msg.roll), float(msg.pitch), float(msg.yaw)
        p, q, r = float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)
        if not _finite(roll, pitch, yaw, p, q, r):
            self.counters.rejected_invalid += 1
            return None
        a = plane_attitude_from_euler(self._plane, roll, pitch, yaw, p, q, r)
        return AttitudeSample(int(msg.time_boot_ms), a.theta_rad, a.theta_rate_rad_s, a.roll_rad, a.yaw_error_rad,
                              p, r, a.thrust_up, a.thrust_lateral, a.body_axes)

    # -- writing ----------------------------------------------------------------------------------------
    @property
    def can_send(self) -> bool:
        """``udpin:`` cannot send before it has heard its peer."""
        conn = self.conn
        if conn is None:
            return False
        if getattr(conn, "udp_server", False):
            return bool(conn.clients)
        return True

    def heartbeat_if_due(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat_s and self.can_send:
            self._next_heartbeat_s = now + 1.0 / self.config.heartbeat_rate_hz
            self.mav.heartbeat_send(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE
            )
            self.counters.sent += 1

    def send_setpoint(
        self,
        time_boot_ms: int,
        roll_rate_rad_s: float,
        pitch_rate_rad_s: float,
        yaw_rate_rad_s: float,
        thrust: float,
    ) -> None:
        """SET_ATTITUDE_TARGET, type_mask 128: body rates (FRD, rad/s) and normalised thrust [0, 1]."""
        if not _finite(roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s, thrust) or not 0.0 <= thrust <= 1.0:
            raise ValueError(
                f"refusing to send a non-finite or out-of-range setpoint: rates=({roll_rate_rad_s}, "
                f"{pitch_rate_rad_s}, {yaw_rate_rad_s}) thrust={thrust}"
            )
        self.mav.set_attitude_target_send(
            int(time_boot_ms),
            self.config.target_system,
            self.config.target_component,
            ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            _IDENTITY_Q,
            roll_rate_rad_s,
            pitch_rate_rad_s,
            yaw_rate_rad_s,
            thrust,
        )
        self.counters.sent += 1

    def send_level_setpoint(self, time_boot_ms: int, yaw_rad: float, thrust: float) -> None:
        """SET_ATTITUDE_TARGET, type_mask 7 (body rates ignored): a level attitude at ``yaw_rad`` (NED, from north)
        and normalised thrust. ArduPilot flies the quaternion (mode_guided set_angle -> input_quaternion): it stops
        a rotation that our last body-rate setpoint would otherwise keep up until GUID_TIMEOUT."""
        if not _finite(yaw_rad, thrust) or not 0.0 <= thrust <= 1.0:
            raise ValueError(f"refusing to send a non-finite or out-of-range level setpoint: yaw={yaw_rad} thrust={thrust}")
        q = (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))
        self.mav.set_attitude_target_send(int(time_boot_ms), self.config.target_system, self.config.target_component,
                                          ATTITUDE_TARGET_TYPEMASK_BODY_RATES_IGNORE, q, 0.0, 0.0, 0.0, thrust)
        self.counters.sent += 1

    def command_long(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.config.target_system, self.config.target_component, command, 0, *p[:7])
        self.counters.sent += 1

    def timesync_request(self, ts1_ns: int) -> None:
        """TIMESYNC request (tc1 = 0): the vehicle answers tc1 = its clock, ts1 echoed."""
        self.mav.timesync_send(0, int(ts1_ns))
        self.counters.sent += 1

    def param_request_read(self, name: str) -> None:
        """PARAM_REQUEST_READ by name (param_index -1)."""
        self.mav.param_request_read_send(self.config.target_system, self.config.target_component,
                                         name.encode("ascii"), -1)
        self.counters.sent += 1

    def set_message_interval(self, message_id: int, interval_us: float) -> None:
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), float(interval_us))

    def statustext(self, severity: int, text: str) -> None:
        if self.can_send:
            self.mav.statustext_send(severity, text.encode("utf-8")[:50])
            self.counters.sent += 1
