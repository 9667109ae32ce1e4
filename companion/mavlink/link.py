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

import fcntl
import logging
import math
import os
import socket
import struct
import sys
import termios
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from pymavlink.dialects.v20 import common as MAV
from pymavlink.generator.mavcrc import x25crc

from companion.mavlink.frames import (
    Plane,
    plane_attitude_from_euler,
    plane_position_from_ned,
)
from companion.mavlink.signing import VERDICT_OK, SignatureChecker
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.transport import DatagramTransport, TransportConnection, TransportFile
from companion.mavlink.telemetry import (
    AttitudeSample,
    PositionSample,
    VehicleHeartbeat,
    px4_main_mode,
    px4_sub_mode,
)

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_OBSTACLE_AVOIDANCE = 196
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE = 128
ATTITUDE_TARGET_TYPEMASK_BODY_RATES_IGNORE = 1 | 2 | 4  # roll, pitch and yaw rate ignored
MSG_ID_ATTITUDE = MAV.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_LOCAL_POSITION_NED = MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED

_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
# Ids that PX4's MAVLink (main of 2025-02) sends and pymavlink's common dialect does not define: 8
# LINK_NODE_STATUS, 380 TIME_ESTIMATE_TO_TARGET, 410 EVENT, 411 CURRENT_EVENT_SEQUENCE (its newer common.xml),
# 436 CURRENT_MODE (development.xml). Nobody reads them: ignored by id from the header (``ignored_type``), not
# counted as bad frames (an unknown id outside this set is).
FOREIGN_DIALECT_MSG_IDS = frozenset({8, 380, 410, 411, 436})
# What the companion reads, by sender: every other frame is dropped from its header, before decoding.
TARGET_MSG_IDS = frozenset({
    MAV.MAVLINK_MSG_ID_HEARTBEAT, MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    MAV.MAVLINK_MSG_ID_COMMAND_ACK, MAV.MAVLINK_MSG_ID_STATUSTEXT, MAV.MAVLINK_MSG_ID_TIMESYNC,
    MAV.MAVLINK_MSG_ID_PARAM_VALUE, MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
})
OBSTACLE_MSG_IDS = frozenset({MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
# ArduPilot's EKF_STATUS_REPORT (ardupilotmega.xml, not in the common dialect we decode with): decoded here
# from the frame (its CRC checked with the message's CRC_EXTRA) for the measurement-robust margin.
MSG_ID_EKF_STATUS_REPORT = 193
EKF_STATUS_REPORT_CRC_EXTRA = 71
_EKF_STATUS_REPORT = struct.Struct("<fffffHf")  # velocity, pos_horiz, pos_vert, compass, terrain, flags, airspeed

def _mavutil():
    """pymavlink's mavutil, imported when a link opens, not when this module is imported: mavutil's import sets
    MAVLINK_DIALECT in the process environment (pymavlink/mavutil.py, 'if not 'MAVLINK_DIALECT' in os.environ'),
    process-global state that importing the product must not change (tests/test_import_side_effects.py)."""
    from pymavlink import mavutil

    return mavutil



def decode_ekf_status_report(frame: bytes) -> tuple[float, float, int] | None:
    """(pos_horiz_variance, pos_vert_variance, flags) of one MAVLink 2 EKF_STATUS_REPORT frame, or None when it
    is not one or its CRC is wrong. MAVLink 2 drops the payload's trailing zeros: they are put back."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return None
    n = frame[1]
    if len(frame) < 12 + n or (frame[7] | frame[8] << 8 | frame[9] << 16) != MSG_ID_EKF_STATUS_REPORT \
            or n > _EKF_STATUS_REPORT.size:
        return None
    crc = x25crc(bytes(frame[1:10 + n]))
    crc.accumulate(bytes([EKF_STATUS_REPORT_CRC_EXTRA]))
    if crc.crc != (frame[10 + n] | frame[11 + n] << 8):
        return None
    f = _EKF_STATUS_REPORT.unpack(bytes(frame[10:10 + n]).ljust(_EKF_STATUS_REPORT.size, b"\0"))
    return f[1], f[2], f[5]
_TELEMETRY_IDS = frozenset({MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
_KNOWN_MSG_IDS = frozenset(MAV.mavlink_map)
# Reading budget per poll (the loop answers between two polls): at most this many datagrams, and at most
# ``LinkConfig.read_budget_s`` of reading, whichever comes first. What is left waits in the socket for the
# next poll, so that a backlog or a flood delays the answer by one budget at most, never for ever.
READ_BUDGET_DATAGRAMS = 256


@dataclass
class ScreenCounts:
    """What :func:`screen_datagram` cut out of one datagram, by reason."""

    v1: int = 0  # MAVLink 1 frames: refused (the companion speaks MAVLink 2 only)
    source: int = 0  # from a system/component the companion does not listen to
    unused: int = 0  # a known message id the companion does not read from that sender
    unknown: int = 0  # a message id not in the dialect
    broken: int = 0  # not a clean run of frames (junk, truncated, an unknown incompatibility flag)

    @property
    def total(self) -> int:
        return self.v1 + self.source + self.unused + self.unknown + self.broken


def screen_datagram(data: bytes, target: tuple[int, int], target_ids: frozenset[int],
                    obstacles: frozenset[int], counts: ScreenCounts) -> bytes:
    """The frames of one UDP datagram worth decoding, judged from their headers alone.

    A MAVLink frame never spans datagrams, so a datagram is a run of whole frames: v2 frames (0xFD,
    len, incompat, compat, seq, sysid, compid, msgid x3, payload, crc x2, +13 signature bytes when
    incompat bit 0 is set) are kept when they come from ``target`` with an id in ``target_ids``, or from
    an ``obstacles`` sysid with compid 196 and an id in OBSTACLE_MSG_IDS. v1 frames (0xFE) are refused;
    anything that does not parse as a frame header ends the datagram (the rest is one broken frame).
    Kept frames still go through the decoder (CRC, signature). Returns the kept bytes (``data`` itself
    when everything is kept); ``counts`` is incremented."""
    i, n, keep, cut = 0, len(data), [], False
    while i < n:
        magic = data[i]
        if magic == 0xFE and n - i >= 8:
            counts.v1 += 1
            cut = True
            i += data[i + 1] + 8
            continue
        if magic != 0xFD or n - i < 12 or data[i + 2] & ~1:
            counts.broken += 1
            cut = True
            break
        end = i + data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
        if end > n:
            counts.broken += 1
            cut = True
            break
        src = (data[i + 5], data[i + 6])
        msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        if src == target:
            ok_ids = target_ids
        elif src[0] in obstacles and src[1] == MAV_COMP_ID_OBSTACLE_AVOIDANCE:
            ok_ids = OBSTACLE_MSG_IDS
        else:
            counts.source += 1
            cut = True
            i = end
            continue
        if msg_id not in ok_ids:
            if msg_id in _KNOWN_MSG_IDS or msg_id in FOREIGN_DIALECT_MSG_IDS:
                counts.unused += 1
            else:
                counts.unknown += 1
            cut = True
        else:
            keep.append(data[i:end])
        i = end
    return b"".join(keep) if cut else data


def screen_stream(data: bytes, target: tuple[int, int]) -> tuple[bytes, list[bytes]]:
    """A TCP read of a backlog, split by its frame headers: (the bytes to decode, the stale frames skipped).

    Skipped: the ``target``'s ATTITUDE and LOCAL_POSITION_NED frames (MAVLink 2, unsigned) that a newer one of
    the same id follows in ``data`` (the loop uses only the newest period). Everything else is kept, in order:
    other frames, MAVLink 1 frames (the dispatch refuses and counts them), and, from the first byte that does
    not start a plausible frame (junk, a lost sync) or the first incomplete frame on, the rest as it is, for
    pymavlink's parser to resynchronise and judge. A kept frame is decoded and CRC-checked as before; a skipped
    one is not decoded, so it is only counted (rate, age), never fused."""
    i, n, frames = 0, len(data), []
    while i < n:
        magic = data[i]
        if magic == 0xFE and n - i >= 8:
            end = i + data[i + 1] + 8
        elif magic == 0xFD and n - i >= 12 and not data[i + 2] & ~1:
            end = i + data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
        else:
            break
        if end > n:
            break
        frames.append((i, end))
        i = end
    last: dict[int, int] = {}
    for k, (a, _b) in enumerate(frames):
        if data[a] == 0xFD and not data[a + 2] & 1 and (data[a + 5], data[a + 6]) == target:
            msg_id = data[a + 7] | data[a + 8] << 8 | data[a + 9] << 16
            if msg_id in _TELEMETRY_IDS:
                last[msg_id] = k
    if not last:
        return data, []
    keep, skipped = [], []
    for k, (a, b) in enumerate(frames):
        frame = data[a:b]
        if data[a] == 0xFD and not data[a + 2] & 1 and (data[a + 5], data[a + 6]) == target:
            msg_id = data[a + 7] | data[a + 8] << 8 | data[a + 9] << 16
            if msg_id in last and last[msg_id] != k:
                skipped.append(frame)
                continue
        keep.append(frame)
    keep.append(data[i:])
    return b"".join(keep), skipped


# -- the fast path of the telemetry and the setpoint -------------------------------------------------------
# pymavlink's generic decoder (parse_buffer: a frame object, a header object, a message object with its
# fields set one by one) costs about 20 us per frame here, its encoder about as much: most of the link's work
# in a period. The two telemetry messages the loop reads every period, and the setpoint it sends, have a fixed
# layout, so they are decoded and encoded here with pymavlink's own metadata (wire format, CRC extra, id) and
# the C CRC pymavlink uses (fastcrc's mcrf4xx). Only the clean case: an unsigned MAVLink 2 frame without flags,
# whole, of one of these ids, with a good CRC. Any other datagram goes through pymavlink's decoder as before
# (so a broken or unusual frame is judged and counted exactly as it was); tests/test_link_fast.py checks that
# both paths give the same values and the same bytes.
try:
    from pymavlink.generator.mavcrc import mcrf4xx as _MCRF4XX  # None without fastcrc
except ImportError:  # pragma: no cover - an older pymavlink
    _MCRF4XX = None


class FastFrame:
    """A telemetry message decoded by :func:`fast_decode` (the attributes the link reads of pymavlink's)."""

    __slots__ = ("src_system", "src_component", "time_boot_ms")
    mtype = ""

    def get_type(self) -> str:
        return self.mtype

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self.src_system

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self.src_component


class FastAttitude(FastFrame):
    __slots__ = ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")
    mtype = "ATTITUDE"

    def __init__(self, src_system, src_component, time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed):
        self.src_system, self.src_component, self.time_boot_ms = src_system, src_component, time_boot_ms
        self.roll, self.pitch, self.yaw = roll, pitch, yaw
        self.rollspeed, self.pitchspeed, self.yawspeed = rollspeed, pitchspeed, yawspeed


class FastPosition(FastFrame):
    __slots__ = ("x", "y", "z", "vx", "vy", "vz")
    mtype = "LOCAL_POSITION_NED"

    def __init__(self, src_system, src_component, time_boot_ms, x, y, z, vx, vy, vz):
        self.src_system, self.src_component, self.time_boot_ms = src_system, src_component, time_boot_ms
        self.x, self.y, self.z, self.vx, self.vy, self.vz = x, y, z, vx, vy, vz


def _fast_spec(msg_class, fast_class):
    """(class, CRC extra byte, payload struct) when pymavlink's wire layout is the fields in order, else None."""
    names = list(msg_class.fieldnames)
    if (list(msg_class.ordered_fieldnames) != names or any(msg_class.array_lengths)
            or names != ["time_boot_ms", *fast_class.__slots__]):
        return None
    return fast_class, bytes([msg_class.crc_extra]), struct.Struct(msg_class.unpacker.format)


_FAST_SPECS = {} if _MCRF4XX is None else {
    mid: spec for mid, spec in (
        (MAV.MAVLINK_MSG_ID_ATTITUDE, _fast_spec(MAV.MAVLink_attitude_message, FastAttitude)),
        (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _fast_spec(MAV.MAVLink_local_position_ned_message, FastPosition)),
    ) if spec is not None
}


def fast_decode(data: bytes) -> tuple[FastFrame, ...] | None:
    """Every frame of a datagram of telemetry (screened: whole frames, headers known), or None when any frame
    is not the clean case (then pymavlink's decoder judges the datagram)."""
    out = []
    i, n = 0, len(data)
    specs = _FAST_SPECS
    while i < n:
        if n - i < 12 or data[i] != 0xFD or data[i + 2] or data[i + 3]:
            return None
        plen = data[i + 1]
        spec = specs.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
        end = i + 12 + plen
        if spec is None or end > n:
            return None
        cls, crc_extra, st = spec
        if plen > st.size or _MCRF4XX(data[i + 1:end - 2] + crc_extra, 0xFFFF) != (data[end - 2] | data[end - 1] << 8):
            return None
        payload = data[i + 10:end - 2]
        if plen < st.size:  # MAVLink 2 drops a payload's trailing zero bytes
            payload += bytes(st.size - plen)
        out.append(cls(data[i + 5], data[i + 6], *st.unpack(payload)))
        i = end
    return tuple(out)


_SET_ATTITUDE_TARGET = MAV.MAVLink_set_attitude_target_message
_SAT_PAYLOAD = struct.Struct(_SET_ATTITUDE_TARGET.unpacker.format)
_SAT_CRC_EXTRA = bytes([_SET_ATTITUDE_TARGET.crc_extra])
_SAT_FAST = (_MCRF4XX is not None and list(_SET_ATTITUDE_TARGET.ordered_fieldnames) == [
    "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "target_system",
    "target_component", "type_mask"] and _SAT_PAYLOAD.format == "<I4fffffBBB")
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC16 = struct.Struct("<H")


def fast_set_attitude_target(mav, time_boot_ms: int, target_system: int, target_component: int, type_mask: int,
                             q, roll_rate: float, pitch_rate: float, yaw_rate: float, thrust: float) -> bytes:
    """The bytes pymavlink's ``set_attitude_target_send`` writes for an unsigned encoder ``mav`` (MAVLink 2),
    written to ``mav.file`` with the encoder's sequence and counters advanced as pymavlink's ``send`` does."""
    payload = _SAT_PAYLOAD.pack(time_boot_ms, q[0], q[1], q[2], q[3], roll_rate, pitch_rate, yaw_rate, thrust,
                                target_system, target_component, type_mask)
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    payload = payload[:n]
    hdr = _V2_HEADER.pack(0xFD, n, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, _SET_ATTITUDE_TARGET.id & 0xFFFF,
                          _SET_ATTITUDE_TARGET.id >> 16)
    frame = hdr + payload + _CRC16.pack(_MCRF4XX(hdr[1:] + payload + _SAT_CRC_EXTRA, 0xFFFF))
    mav.file.write(frame)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(frame)
    return frame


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
    rejected_v1: int = 0  # MAVLink 1 frames: refused (MAVLink 2 only)
    polls_cut: int = 0  # polls that stopped at their reading budget with data still waiting
    stale_datagrams: int = 0  # telemetry-only datagrams not decoded: a newer one came in the same poll
    stale_frames: int = 0  # TCP catch-up (Link.catch_up): telemetry frames not decoded, a newer one followed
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
            "rejected_v1": self.rejected_v1,
            "polls_cut": self.polls_cut,
            "stale_datagrams": self.stale_datagrams,
            "stale_frames": self.stale_frames,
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
    read_budget_s: float = 0.001  # at most this long reading per poll (the runtime sets a fraction of its period)
    read_budget_datagrams: int = READ_BUDGET_DATAGRAMS
    receive_buffer_bytes: int = 4 * 1024 * 1024  # UDP: room for ~1 s of a 10k frames/s flood
    tlog_path: str | None = None  # write every frame received and sent to this .tlog (companion/mavlink/tlog.py)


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
        transport: DatagramTransport | None = None,
    ) -> None:
        self.config = config
        # given a transport, the link's datagrams go through it instead of a socket (companion/mavlink/transport.py)
        self.transport = transport
        self.handler = handler
        self.clock = wall_clock
        self.counters = LinkCounters()
        # UDP: when True, what arrived after the newest ATTITUDE of a poll is held back to the next poll (in
        # order, before what comes then). The runtime's start-up sets it: it then decides right after answering
        # an ATTITUDE knowing exactly what the vehicle sent before it, whatever the scheduling (docs/defects-19.md).
        self.hold_after_last_attitude = False
        self._held: list[tuple[tuple, int]] = []
        self.conn = None
        self.tlog: TlogWriter | None = None
        self._next_heartbeat_s = 0.0
        self._obstacles = frozenset(config.obstacle_sysids)
        self._target = (config.target_system, config.target_component)
        self.heard_target = False
        self.backlog = False  # the last poll stopped at its reading budget: more was waiting
        self.receive_buffer_bytes: int | None = None  # UDP: what the kernel granted
        self._udp = False
        self._signed = False
        self._refused_signed: str | None = None
        self._checker: SignatureChecker | None = None
        self._require_signed = False
        self._plane = Plane(config.plane_heading_rad, config.plane_offset_m)
        self._on_param_value = getattr(handler, "on_param_value", None)
        self._on_timesync = getattr(handler, "on_timesync", None)
        self._on_estimator_status = getattr(handler, "on_estimator_status", None)
        self._on_ekf_status = getattr(handler, "on_ekf_status_report", None)
        self._on_skipped = getattr(handler, "on_telemetry_skipped", None)
        ids = set(TARGET_MSG_IDS)
        if self._on_param_value is None:
            ids.discard(MAV.MAVLINK_MSG_ID_PARAM_VALUE)
        if self._on_timesync is None:
            ids.discard(MAV.MAVLINK_MSG_ID_TIMESYNC)
        if self._on_estimator_status is None:
            ids.discard(MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
        if self._on_ekf_status is not None:
            ids.add(MSG_ID_EKF_STATUS_REPORT)
        self._target_ids = frozenset(ids)
        self._screen = ScreenCounts()

    # -- lifetime ---------------------------------------------------------------------------------------
    def open(self) -> None:
        # MAVLink 2 only. pymavlink's documented switch is this environment variable, read each time
        # mavlink_connection(dialect=...) loads the dialect: set here, when a link opens, not at import.
        os.environ["MAVLINK20"] = "1"
        if self.transport is not None:
            self._open_transport()
            if self.config.tlog_path is not None:
                self._attach_tlog(TlogWriter(self.config.tlog_path))
            return
        self.conn = _mavutil().mavlink_connection(
            self.config.connect,
            source_system=self.config.source_system,
            source_component=self.config.source_component,
            dialect="common",
            autoreconnect=False,
        )
        self.mav = self.conn.mav
        if self.config.tlog_path is not None:
            self._attach_tlog(TlogWriter(self.config.tlog_path))
        key = self.config.signing_key
        self._signed = key is not None
        self._require_signed = self._signed and self.config.require_signing
        if key is not None:
            self._checker = SignatureChecker(key, self.mav.signing)
            self.conn.setup_signing(
                key,
                sign_outgoing=True,
                allow_unsigned_callback=self._allow_unsigned,
                link_id=self.config.signing_link_id,
            )
            # The one pymavlink method replaced: its decoder calls mav.check_signature(frame, sysid, compid) for
            # every signed frame, by attribute, and offers no public hook instead. pymavlink's own records the
            # frame's timestamp before it checks the signature (2.4), so one forged frame with a high
            # timestamp would shut the vehicle's genuine stream out; ours (companion/mavlink/signing.py)
            # checks the signature first, as the reference C library does.
            self.mav.check_signature = self._check_signature
        self._udp = isinstance(self.conn, _mavutil().mavudp) and hasattr(self.mav, "buf_len")
        if self._udp:
            self.receive_buffer_bytes = self._grow_receive_buffer(self.conn.port)
        self._kernel_ts = False
        if self._udp and sys.platform.startswith("linux"):
            try:
                self.conn.port.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._kernel_ts = True
            except OSError:
                self._kernel_ts = False

    def _attach_tlog(self, tlog: TlogWriter) -> None:
        """Log what is sent where every send ends: the connection's write (each frame as packed, signed or not);
        what is received is logged where it is read (_poll_datagrams: each datagram as it arrived, before any
        screening; _poll_stream: each decoded frame)."""
        self.tlog = tlog
        out = self.mav.file  # where pymavlink's mav.send writes: the connection itself, or a transport's file
        raw_write = out.write

        def write(buf) -> None:
            raw_write(buf)
            tlog.write(bytes(buf))

        out.write = write  # the instance's attribute: pymavlink's mav.send calls mav.file.write(buf)

    def _open_transport(self) -> None:
        """A link on a DatagramTransport: pymavlink's encoder and decoder as on UDP, the bytes through the
        transport (no kernel timestamps: a datagram's arrival is when it reached the transport)."""
        cfg = self.config
        self.mav = MAV.MAVLink(TransportFile(self.transport), srcSystem=cfg.source_system,
                               srcComponent=cfg.source_component, use_native=_mavutil().default_native)
        self.mav.robust_parsing = True  # as pymavlink's connections set it
        self.conn = TransportConnection(self.transport, self.mav)
        self._udp = True
        self._kernel_ts = False
        key = cfg.signing_key
        self._signed = key is not None
        self._require_signed = self._signed and cfg.require_signing
        if key is not None:
            self._checker = SignatureChecker(key, self.mav.signing)
            # pymavlink's own setup (the signing fields and the initial timestamp), on this connection
            _mavutil().mavfile.setup_signing(self.conn, key, sign_outgoing=True,
                                          allow_unsigned_callback=self._allow_unsigned, link_id=cfg.signing_link_id)
            self.mav.check_signature = self._check_signature

    def _grow_receive_buffer(self, sock) -> int:
        """Ask for a receive buffer of ``receive_buffer_bytes`` (SO_RCVBUFFORCE where allowed, else SO_RCVBUF,
        which the kernel caps at net.core.rmem_max): a loop that was descheduled for a while, or a flood of
        junk, then queues instead of overflowing, which would drop the vehicle's datagrams with the junk.
        Returns what the kernel granted (it reports twice the usable size)."""
        want = self.config.receive_buffer_bytes
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is None:
                continue
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, want)
                break
            except OSError:
                continue
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if got < want:
            log.info("UDP receive buffer %d bytes (asked for %d; net.core.rmem_max caps it without privileges)",
                     got, want)
        return got

    # -- signing ----------------------------------------------------------------------------------------
    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's hook for a signed frame (see open()): the companion's one check, signing.py."""
        verdict = self._checker.check(msgbuf, src_system, src_component)
        if verdict == VERDICT_OK:
            return True
        self._refused_signed = verdict
        return False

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
        try:
            if self.conn is not None:
                try:
                    self.conn.close()
                finally:
                    self.conn = None
        finally:
            if self.tlog is not None:
                self.tlog.close()  # flushes the buffered log

    def __enter__(self) -> "Link":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading ----------------------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` for data, then read and dispatch what is there, within the reading budget
        (``read_budget_datagrams``, ``read_budget_s``): a backlog is read over several polls, never all at once."""
        self.heartbeat_if_due()
        conn = self.conn
        self.backlog = False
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
        self.backlog = False
        if not conn.select(timeout_s):
            return 0
        if self._udp:
            return self._poll_datagrams()
        return self._poll_stream()

    def _poll_stream(self) -> int:
        """TCP / serial: pymavlink's stream parser, at most ``read_budget_datagrams`` messages per poll."""
        n = 0
        deadline = time.perf_counter() + self.config.read_budget_s
        while n < self.config.read_budget_datagrams:
            got = self._recv_stream_message()
            if got is None:
                return n
            n += got
            if time.perf_counter() >= deadline:
                break
        if self._stream_pending() == 0 and self.mav.buf_len() == 0:
            return n  # the budget ran out just as the socket was read empty: not behind
        self.counters.polls_cut += 1
        self.backlog = True
        return n

    def _stream_pending(self) -> int | None:
        """Bytes waiting in a TCP socket (FIONREAD); None for a stream that cannot say (serial, a transport)."""
        sock = getattr(self.conn, "port", None)
        if self._udp or not isinstance(sock, socket.socket):
            return None
        try:
            return int.from_bytes(fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0"), sys.byteorder)
        except OSError:
            return None

    def catch_up(self, cap_s: float) -> None:
        """Read through a backlog to the newest sample, for at most ``cap_s`` (wall), then stop (``backlog``
        says whether more is still waiting). UDP and transports: more bounded polls (each skips the stale
        telemetry datagrams undecoded, _poll_datagrams). A TCP socket: what is waiting in it (FIONREAD) is read
        at once and screened by its frame headers (:func:`screen_stream`, cheap); the vehicle's ATTITUDE and
        LOCAL_POSITION_NED frames that a newer one of the same id follows are skipped undecoded (reported to the
        handler's ``on_telemetry_skipped`` for the stream's rate and age, counted in ``stale_frames``), every
        other frame goes on to pymavlink's parser and the dispatch as in :meth:`_poll_stream`. With signing
        nothing is skipped (every frame's signature is checked). Serial and other streams: bounded polls."""
        deadline = time.perf_counter() + cap_s
        sock = None if (self._udp or self.conn is None) else getattr(self.conn, "port", None)
        if not isinstance(sock, socket.socket) or self._signed:
            while self.backlog and time.perf_counter() < deadline:
                self.poll(0.0)
            return
        self.backlog = False
        while time.perf_counter() < deadline:
            pending = self._stream_pending() or 0
            if pending <= 0:
                self._parse_buffered(deadline)  # what the parser still holds
                return
            try:
                chunk = sock.recv(min(pending, 1 << 20), socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                continue
            if not chunk:
                return  # EOF: the next poll reports it as pymavlink does
            mav = self.mav
            data = bytes(mav.buf[mav.buf_index:]) + chunk  # a partial frame the parser held comes first
            mav.buf, mav.buf_index = bytearray(), 0
            mav.expected_length = 8  # pymavlink's start state (HEADER_LEN_V1 + 2): parse the next frame afresh
            arrival_ns = time.time_ns()
            keep, skipped = screen_stream(data, self._target)
            if self.tlog is not None:
                for frame in skipped:
                    self.tlog.write(frame, arrival_ns)
            wall_s = self.clock()
            for frame in skipped:
                self.counters.stale_frames += 1
                self.counters.received += 1
                if self._on_skipped is not None:
                    t_ms = int.from_bytes(frame[10:10 + min(4, frame[1])].ljust(4, b"\x00"), "little")
                    self._on_skipped(frame[7] | frame[8] << 8 | frame[9] << 16, t_ms, wall_s)
            mav.buf.extend(keep)
            self._parse_buffered(deadline)
        self.backlog = True

    def _parse_buffered(self, deadline: float) -> None:
        """Dispatch what pymavlink's parser holds (after :meth:`catch_up`), as _poll_stream does; a partial frame
        at its end is completed from the socket by recv_msg."""
        while self.mav.buf_len() > 0:
            if self._recv_stream_message() is None:
                return
            if time.perf_counter() >= deadline:
                self.backlog = True
                return

    def _recv_stream_message(self) -> int | None:
        """One message from pymavlink's stream parser, written to the .tlog and dispatched: 1, or 0 for an
        undecodable frame (counted in bad_frames; a decoder error must never take the loop down), or None when
        the parser has nothing (a partial frame waits for more bytes)."""
        arrival_ns = time.time_ns()
        try:
            msg = self.conn.recv_msg()
        except Exception as exc:  # noqa: BLE001
            self.counters.bad_frames += 1
            log.debug("undecodable frame: %s", exc)
            return 0
        if msg is None:
            return None
        if self.tlog is not None and msg.get_type() != "BAD_DATA":
            self.tlog.write(msg.get_msgbuf(), arrival_ns)
        self._dispatch(msg, arrival_ns)
        return 1

    def _recv_datagram(self, sock):
        """(data, kernel arrival ns, peer address), or None when the socket is empty."""
        while True:
            try:
                data, anc, _flags, addr = sock.recvmsg(65535, 64)
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:
                continue
            arrival_ns = 0
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    arrival_ns = sec * 1_000_000_000 + nsec
            return data, arrival_ns or time.time_ns(), addr

    def _take_screen_counts(self) -> None:
        sc, c = self._screen, self.counters
        if sc.total:
            c.received += sc.total
            c.rejected_v1 += sc.v1
            c.rejected_source += sc.source
            c.ignored_type += sc.unused
            c.bad_frames += sc.unknown + sc.broken
            self._screen = ScreenCounts()

    # Long (about 65 lines): one poll in its order (read and screen, skip stale telemetry, hold what follows the
    # newest ATTITUDE, dispatch), the passes sharing the poll's lists; 7 of its lines are the docstring.
    def _poll_datagrams(self) -> int:
        """UDP, in two passes. Read: up to ``read_budget_datagrams`` datagrams within ``read_budget_s``, each
        screened by its frame headers (:func:`screen_datagram`, cheap). Decode: every kept datagram in arrival
        order, except a datagram of telemetry alone (the target's ATTITUDE / LOCAL_POSITION_NED, obstacles'
        LOCAL_POSITION_NED) when a newer one of the same senders and ids follows in the same poll: the loop uses only the newest
        period, so a backlog costs reading, not decoding (counted in ``stale_datagrams``; not with signing,
        where every frame's signature is checked and a refused one counted). Returns the number of messages
        dispatched."""
        transport = self.transport
        sock = self.conn.port if transport is None else None
        budget = self.config.read_budget_datagrams
        deadline = time.perf_counter() + self.config.read_budget_s
        got: list[tuple[bytes, int, object, frozenset | None]] = []
        drained = False
        for k in range(budget):
            if k and time.perf_counter() >= deadline:
                break
            if transport is None:
                d = self._recv_datagram(sock)
            else:
                d = transport.recv()
                if d is not None:
                    d = (d[0], d[1], None)
            if d is None:
                drained = True
                break
            data, arrival_ns, addr = d
            if self.tlog is not None:
                self.tlog.write(data, arrival_ns)
            if data:
                data = screen_datagram(data, self._target, self._target_ids, self._obstacles, self._screen)
            if data:
                # with signing every frame is verified (and a refused one counted): no stale skipping
                got.append((data, arrival_ns, addr, None if self._signed else self._telemetry_only(data)))
        self._take_screen_counts()
        if not drained:
            self.counters.polls_cut += 1
            self.backlog = True
        last_of_kind = {g[3]: i for i, g in enumerate(got) if g[3] is not None}
        decoded: list[tuple[tuple, int]] = self._held
        self._held = []
        for i, (data, arrival_ns, addr, kind) in enumerate(got):
            if kind is not None and last_of_kind[kind] != i:
                self.counters.stale_datagrams += 1
                if self._on_skipped is not None:
                    self._report_skipped(data)
                continue
            msgs = fast_decode(data) if kind is not None else None
            if msgs is None:
                msgs = self._decode_datagram(data, addr)
            elif addr is not None:
                self._remember_peer(addr)  # as _decode_datagram: a peer whose frames we accept and decoded
            decoded.append((msgs, arrival_ns))
        if self.hold_after_last_attitude:
            # before the mission (lockstep repeatability, issue 19): what came after the newest ATTITUDE waits for
            # the next poll, so that what is handled with a period's answer does not depend on how reads batched
            last = max((i for i, (msgs, _) in enumerate(decoded) if any(m.get_type() == "ATTITUDE" for m in msgs)),
                       default=None)
            if last is not None:
                decoded, self._held = decoded[:last + 1], decoded[last + 1:]
        n = 0
        for msgs, arrival_ns in decoded:
            for msg in msgs:
                n += 1
                self._dispatch(msg, arrival_ns)
        return n

    def _report_skipped(self, data: bytes) -> None:
        """Tell the handler which of the vehicle's samples a skipped datagram held (message id, time_boot_ms:
        the first field of both ATTITUDE and LOCAL_POSITION_NED), so that stream rates and staleness count them.
        Not decoded, so not CRC-checked: only for counting, never for the estimate. (A moving obstacle's
        skipped samples are not reported: its tracker judges staleness from the samples it is given.)"""
        i, n, wall_s = 0, len(data), self.clock()
        while i < n:
            length = data[i + 1]
            if (data[i + 5], data[i + 6]) == self._target:
                payload = data[i + 10:i + 10 + min(4, length)]
                t_ms = int.from_bytes(payload.ljust(4, b"\x00"), "little")
                self._on_skipped(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, t_ms, wall_s)
            i += length + 12 + (13 if data[i + 2] & 1 else 0)

    def _telemetry_only(self, data: bytes) -> frozenset | None:
        """The kind of a screened datagram that holds only telemetry (the target's ATTITUDE /
        LOCAL_POSITION_NED, a moving obstacle's LOCAL_POSITION_NED): the set of its (sender, message id);
        None for any other datagram."""
        i, n, kind = 0, len(data), set()
        while i < n:
            src = (data[i + 5], data[i + 6])
            msg_id = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            if not (msg_id in _TELEMETRY_IDS if src == self._target else msg_id in OBSTACLE_MSG_IDS
                    and src[1] == MAV_COMP_ID_OBSTACLE_AVOIDANCE):
                return None
            kind.add((src, msg_id))
            i += data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
        return frozenset(kind)

    def _decode_datagram(self, data: bytes, addr) -> tuple:
        """Parse one datagram on its own. A MAVLink frame never spans datagrams, so bytes left over at its end
        are a broken frame: counted and discarded, so that they cannot swallow the start of the next, good
        datagram (pymavlink's stream parser would carry them over)."""
        mav = self.mav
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
        # What mavudp.recv() does: remember the peer so that we can answer it; here only a peer that sent a
        # frame we accept from its header and that decoded (with signing required: an authenticated one).
        # Else every spoofed source address, a junk flood's too, would get a copy of all we send (udpin
        # answers every peer it heard), multiplying our sends.
        if any(m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN") for m in msgs):
            self._remember_peer(addr)
        return tuple(msgs)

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
        if isinstance(msg, FastFrame):  # a clean MAVLink 2 telemetry frame (fast_decode)
            src = (msg.src_system, msg.src_component)
            if src == self._target:
                self.heard_target = True
                self._dispatch_target(msg, msg.mtype, arrival_ns)
                return
            if src[0] in self._obstacles and src[1] == MAV_COMP_ID_OBSTACLE_AVOIDANCE and msg.mtype == "LOCAL_POSITION_NED":
                sample = self._position(msg)
                if sample is not None:
                    c.accepted += 1
                    self.handler.on_obstacle(src[0], sample, self.clock())
                return
            c.rejected_source += 1  # (the screen lets no other through)
            return
        mtype = msg.get_type()
        buf = msg.get_msgbuf()
        if buf and buf[0] == 0xFE:  # MAVLink 1 (the stream path; UDP screens it out before decoding)
            c.rejected_v1 += 1
            return
        if mtype == "UNKNOWN_193" and self._on_ekf_status is not None and not self._require_signed \
                and len(buf) > 6 and (buf[5], buf[6]) == self._target:  # (pymavlink leaves an unknown's header 0)
            got = decode_ekf_status_report(buf)
            if got is None or not (_finite(got[0], got[1]) and got[0] >= 0.0 and got[1] >= 0.0):
                c.rejected_invalid += 1
                return
            self.heard_target = True
            c.accepted += 1
            self._on_ekf_status(got[0], got[1], got[2])
            return
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            if mtype.startswith("UNKNOWN_") and mtype[8:].isdigit() and int(mtype[8:]) in FOREIGN_DIALECT_MSG_IDS:
                c.ignored_type += 1
                return
            if "signature" in str(getattr(msg, "reason", "")):
                c.rejected_unsigned += 1
            else:
                c.bad_frames += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == self._target:
            self.heard_target = True
            self._dispatch_target(msg, mtype, arrival_ns)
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

    def _dispatch_target(self, msg, mtype: str, arrival_ns: int) -> None:  # noqa: C901 - one branch per type
        """A message of the target vehicle, by type (a flat switch: 65 lines, one short branch per type)."""
        c = self.counters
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
        elif mtype == "ESTIMATOR_STATUS" and self._on_estimator_status is not None:
            h, v = float(msg.pos_horiz_accuracy), float(msg.pos_vert_accuracy)
            if not (_finite(h, v) and h >= 0.0 and v >= 0.0):
                c.rejected_invalid += 1
                return
            c.accepted += 1
            self._on_estimator_status(h, v)
        elif mtype == "STATUSTEXT":
            c.accepted += 1
            text = msg.text
            if isinstance(text, bytes):
                text = text.decode("utf-8", "replace")
            self.handler.on_statustext(int(msg.severity), str(text).rstrip("\x00"))
        else:
            c.ignored_type += 1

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
        if _SAT_FAST and not self.mav.signing.sign_outgoing and self.mav.send_callback is None:
            fast_set_attitude_target(self.mav, int(time_boot_ms), self.config.target_system,
                                     self.config.target_component, ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                                     _IDENTITY_Q, roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s, thrust)
        else:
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

    def param_set(self, name: str, value: float, param_type: int) -> None:
        """PARAM_SET by name; the vehicle answers with PARAM_VALUE (what it now holds)."""
        if not _finite(value):
            raise ValueError(f"refusing to send a non-finite PARAM_SET {name} = {value}")
        self.mav.param_set_send(self.config.target_system, self.config.target_component, name.encode("ascii"),
                                float(value), int(param_type))
        self.counters.sent += 1

    def set_message_interval(self, message_id: int, interval_us: float) -> None:
        self.command_long(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, float(message_id), float(interval_us))

    def statustext(self, severity: int, text: str) -> None:
        if self.can_send:
            self.mav.statustext_send(severity, text.encode("utf-8")[:50])
            self.counters.sent += 1
