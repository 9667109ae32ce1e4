"""Lean MAVLink 2 framing of the per-period telemetry, and MAVLink 2 signing for the vehicle.

pymavlink's generic ``send`` costs ~10 us per message here, a third of a lockstep period's budget.
:class:`FastSender` uses pymavlink's own message metadata (wire struct format, CRC extra, id) and the
encoder's sequence counter, signing state and file, and produces byte-identical frames, signed or not
(tests/test_sim_fastpack.py and tests/test_signing.py compare them with pymavlink's).

Signing (https://mavlink.io/en/guide/message_signing.html): a signed frame has incompat flag 0x01 and 13
more bytes: link id, a 48-bit timestamp (10 us units since 2015-01-01 GMT, +1 per frame sent on a stream),
and the first 6 bytes of SHA-256(secret key + header + payload + CRC + link id + timestamp).
:class:`SignatureVerifier` checks inbound frames in the order of the reference C library: the signature
first, then the timestamp against the last one accepted for that (link id, sysid, compid) stream, so that a
forged frame can never move a stream's timestamp (pymavlink 2.4 updates it before checking the signature,
which lets a forger with a high timestamp shut a genuine stream out).
"""

from __future__ import annotations

import hashlib
import struct
from typing import Any

from pymavlink.generator import mavcrc
from pymavlink.generator.mavcrc import x25crc

_MCRF4XX = mavcrc.mcrf4xx  # fastcrc's C implementation when installed, else None

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_LINK_TS = struct.Struct("<BQ")  # link id + timestamp; only the first 7 bytes go on the wire

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
EPOCH_2015_UNIX_S = 1420070400  # the signing timestamp's epoch
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
NEW_STREAM_WINDOW = 6_000_000  # a new stream is accepted if its timestamp is at most 1 min behind ours

VERDICT_OK = "ok"
VERDICT_UNSIGNED = "unsigned"
VERDICT_BAD_SIGNATURE = "bad_signature"
VERDICT_REPLAY = "replay"


def signing_timestamp(unix_time_s: float) -> int:
    """The signing timestamp (10 us units since 2015-01-01 GMT) of a Unix time."""
    return max(0, int((unix_time_s - EPOCH_2015_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def signature(key: bytes, frame_without_signature: bytes, link_id: int, timestamp: int) -> bytes:
    """The 13-byte signature block for a frame (header with the signed flag set, payload and CRC)."""
    link_ts = _LINK_TS.pack(link_id, timestamp)[:7]
    return link_ts + hashlib.sha256(key + frame_without_signature + link_ts).digest()[:6]


class FastSender:
    def __init__(self, mav: Any, msg_class: type) -> None:
        self.mav = mav
        self.msg_class = msg_class
        self.payload = struct.Struct(msg_class.unpacker.format)
        self.crc_extra = bytes([msg_class.crc_extra])
        self.msg_id = msg_class.id

    def send(self, *fields: Any) -> None:
        mav = self.mav
        flat = []
        for f in fields:
            if isinstance(f, (list, tuple)):
                flat.extend(f)
            else:
                flat.append(f)
        payload = self.payload.pack(*flat)
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:  # MAVLink 2 drops trailing zero bytes of the payload
            n -= 1
        payload = payload[:n]
        sig = mav.signing
        signed = sig.sign_outgoing
        hdr = _HEADER.pack(0xFD, n, IFLAG_SIGNED if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                           self.msg_id & 0xFFFF, self.msg_id >> 16)
        body = hdr[1:] + payload + self.crc_extra
        if _MCRF4XX is not None:
            crc = _MCRF4XX(body, 0xFFFF)
        else:
            crc = x25crc(body).crc
        frame = hdr + payload + _CRC.pack(crc)
        if signed:
            frame += signature(sig.secret_key, frame, sig.link_id, sig.timestamp)
            sig.timestamp += 1
        mav.file.write(frame)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)


class FastSetpoint:
    """A SET_ATTITUDE_TARGET decoded by :func:`fast_decode_setpoint`: the attributes the vehicle reads of
    pymavlink's message (``_msgbuf``: the frame, which the signature verifier judges; ``_peer``: set by the
    endpoint)."""

    __slots__ = ("_msgbuf", "_peer", "_src", "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate",
                 "body_yaw_rate", "thrust", "target_system", "target_component", "type_mask")

    def get_type(self) -> str:
        return "SET_ATTITUDE_TARGET"

    def get_msgbuf(self) -> bytes:
        return self._msgbuf

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[1]

    def __repr__(self) -> str:
        return (f"FastSetpoint(time_boot_ms={self.time_boot_ms}, rates=({self.body_roll_rate}, "
                f"{self.body_pitch_rate}, {self.body_yaw_rate}), thrust={self.thrust}, type_mask={self.type_mask})")


def _setpoint_layout() -> tuple[int, bytes, struct.Struct] | None:
    """(message id, CRC extra, payload struct) of SET_ATTITUDE_TARGET when pymavlink's wire layout is the one
    decoded here, else None (then every frame goes through pymavlink's parser)."""
    from pymavlink.dialects.v20 import common as mavlink2

    cls = mavlink2.MAVLink_set_attitude_target_message
    if _MCRF4XX is None or cls.unpacker.format != "<I4fffffBBB" or list(cls.ordered_fieldnames) != [
            "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "target_system",
            "target_component", "type_mask"]:
        return None
    return cls.id, bytes([cls.crc_extra]), struct.Struct(cls.unpacker.format)


_SETPOINT = _setpoint_layout()


def fast_decode_setpoint(data: bytes) -> FastSetpoint | None:
    """A datagram that is exactly one clean SET_ATTITUDE_TARGET frame (MAVLink 2, no incompat or compat flags,
    so unsigned; a good CRC; a payload no longer than the message's), decoded without pymavlink's generic
    parser (about 20 us a frame there, the vehicle's largest per-period cost after the physics). None for
    anything else: then pymavlink's parser judges the datagram as before (tests/test_sim_fastpack.py checks
    both give the same values)."""
    spec = _SETPOINT
    n = len(data)
    if spec is None or n < 12 or data[0] != 0xFD or data[2] or data[3]:
        return None
    msg_id, crc_extra, st = spec
    plen = data[1]
    if n != 12 + plen or plen > st.size or (data[7] | data[8] << 8 | data[9] << 16) != msg_id:
        return None
    if _MCRF4XX(data[1:10 + plen] + crc_extra, 0xFFFF) != (data[n - 2] | data[n - 1] << 8):
        return None
    payload = data[10:10 + plen]
    if plen < st.size:  # MAVLink 2 drops a payload's trailing zero bytes
        payload += bytes(st.size - plen)
    t_ms, q0, q1, q2, q3, p, q, r, thrust, ts, tc, mask = st.unpack(payload)
    m = FastSetpoint()
    m._msgbuf, m._peer, m._src = bytes(data), None, (data[5], data[6])
    m.time_boot_ms, m.q = t_ms, [q0, q1, q2, q3]
    m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust = p, q, r, thrust
    m.target_system, m.target_component, m.type_mask = ts, tc, mask
    return m


class SignatureVerifier:
    """Checks inbound frames against one secret key; counts each refusal class.

    ``local`` is the vehicle's own signing state (pymavlink ``MAVLinkSigning``): a new stream must not be more
    than a minute behind its timestamp, and an accepted timestamp raises it (both as the spec says).
    One verifier serves every endpoint, so a frame captured on one link is a replay on every other.
    """

    def __init__(self, key: bytes, local: Any) -> None:
        if len(key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
        self.key = bytes(key)
        self.local = local
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts = {VERDICT_OK: 0, VERDICT_UNSIGNED: 0, VERDICT_BAD_SIGNATURE: 0, VERDICT_REPLAY: 0}

    def check_frame(self, frame: bytes) -> str:
        """The verdict on one whole frame (MAVLink 1 or 2, with its signature block if any)."""
        if len(frame) < 12 or frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED:
            return VERDICT_UNSIGNED
        if len(frame) < 12 + SIGNATURE_LEN or frame[1] + 12 + SIGNATURE_LEN != len(frame):
            return VERDICT_BAD_SIGNATURE
        block = frame[-SIGNATURE_LEN:]
        digest = hashlib.sha256(self.key + frame[:-6]).digest()[:6]
        if digest != block[7:]:
            return VERDICT_BAD_SIGNATURE
        link_id = block[0]
        timestamp = int.from_bytes(block[1:7], "little")
        key = (link_id, frame[5], frame[6])
        last = self.streams.get(key)
        if last is None:
            if timestamp + NEW_STREAM_WINDOW < self.local.timestamp:
                return VERDICT_REPLAY  # too old for a new stream: a frame captured earlier
        elif timestamp <= last:
            return VERDICT_REPLAY
        self.streams[key] = timestamp
        if timestamp > self.local.timestamp:
            self.local.timestamp = timestamp
        return VERDICT_OK

    def check(self, msg: Any) -> str:
        """Verdict on a decoded pymavlink message (from its raw ``_msgbuf``), counted."""
        buf = getattr(msg, "_msgbuf", None)
        verdict = VERDICT_UNSIGNED if buf is None else self.check_frame(bytes(buf))
        self.counts[verdict] += 1
        return verdict
