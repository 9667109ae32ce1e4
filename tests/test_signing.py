"""MAVLink 2 signing on both sides (issue 6): byte-exact signed frames, the verifier's refusal classes, key
files, and real processes on loopback: a vehicle that refuses unsigned, forged and replayed commands (no
effect, no ACK), and a signed flight of scenario (a) that a spoofer on the same ports cannot disturb."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import common as mav2

from sim_vehicle.cli import main as vehicle_main
from sim_vehicle.config import VehicleConfig, load_scenario_world, load_vehicle_config
from sim_vehicle.errors import VehicleConfigError
from sim_vehicle.fastpack import (
    NEW_STREAM_WINDOW,
    VERDICT_BAD_SIGNATURE,
    VERDICT_OK,
    VERDICT_REPLAY,
    VERDICT_UNSIGNED,
    FastSender,
    SignatureVerifier,
    signature,
    signing_timestamp,
)
from sim_vehicle.server import VehicleServer

ROOT = Path(__file__).resolve().parents[1]
SCEN_A = ROOT / "config" / "scenarios" / "a.yaml"
KEY = bytes(range(1, 33))
WRONG_KEY = bytes(32 - i for i in range(32))
MAV_CMD_ARM_DISARM, MAV_CMD_DO_SET_MODE = 400, 176
PX4_OFFBOARD = 6 << 16
PX4_AUTO, PX4_AUTO_LOITER, PX4_AUTO_LAND = 4, 3, 6


class _Sink:
    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, b):
        self.frames.append(bytes(b))


def _encoder(sysid, compid, key=KEY, link_id=3, timestamp=None, sink=None):
    enc = mav2.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
    enc.signing.secret_key = key
    enc.signing.sign_outgoing = True
    enc.signing.link_id = link_id
    enc.signing.timestamp = signing_timestamp(time.time()) if timestamp is None else timestamp
    return enc


def _verifying_decoder(key=KEY):
    """pymavlink's own checker, signatures required (no unsigned callback)."""
    dec = mav2.MAVLink(None)
    dec.signing.secret_key = key
    dec.signing.timestamp = 0
    dec.robust_parsing = True
    return dec


# ------------------------------------------------------------------------------------------ framing


def test_signing_timestamp_golden_values():
    assert signing_timestamp(1420070400.0) == 0  # 2015-01-01 00:00:00 GMT
    assert signing_timestamp(1420070401.0) == 100_000  # 10 us units
    assert signing_timestamp(1420070400.0 + 86400.0) == 8_640_000_000
    assert signing_timestamp(0.0) == 0  # never negative


@pytest.mark.parametrize(
    "cls, fields",
    [
        (mav2.MAVLink_attitude_message, (1234, 0.0, -0.1745, 0.0, 0.0, 0.25, 0.0)),
        (mav2.MAVLink_attitude_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # 1-byte payload
        (mav2.MAVLink_local_position_ned_message, (4_000_000_000, 2.0, 0.0, -3.0, 0.5, 0.0, -1.0)),
        (mav2.MAVLink_attitude_quaternion_message,
         (8, math.cos(0.1), 0.0, math.sin(0.1), 0.0, 0.0, -0.2, 0.0, [0.0, 0.0, 0.0, 0.0])),
    ],
)
def test_fast_signed_frames_equal_pymavlink_signed_frames(cls, fields):
    ts0 = signing_timestamp(time.time())
    a_sink, b_sink = _Sink(), _Sink()
    a = _encoder(101, 196, link_id=7, timestamp=ts0, sink=a_sink)
    b = _encoder(101, 196, link_id=7, timestamp=ts0, sink=b_sink)
    fast = FastSender(b, cls)
    for _ in range(300):  # across a sequence wrap
        a.send(cls(*fields))
        fast.send(*fields)
    assert a_sink.frames == b_sink.frames
    assert (a.seq, a.signing.timestamp) == (b.seq, b.signing.timestamp) == (300 % 256, ts0 + 300)
    assert all(f[2] & 0x01 and f[-13] == 7 for f in b_sink.frames)  # signed flag, link id
    dec = _verifying_decoder()
    msgs = dec.parse_buffer(b"".join(b_sink.frames))
    assert len(msgs) == 300 and {m.get_type() for m in msgs} == {cls.msgname}
    assert dec.signing.goodsig_count == 300 and dec.signing.badsig_count == 0
    # With another key pymavlink refuses every one of them: the signature really depends on the key.
    dec = _verifying_decoder(WRONG_KEY)
    assert all(m.get_type() == "BAD_DATA" for m in dec.parse_buffer(b"".join(b_sink.frames)))


def test_signature_block_is_sha256_of_key_frame_link_and_timestamp():
    import hashlib

    sink = _Sink()
    enc = _encoder(1, 1, link_id=2, timestamp=0x0102030405, sink=sink)
    enc.heartbeat_send(2, 12, 0, 0, 3)
    frame = sink.frames[0]
    body = frame[:-13]
    assert frame[-13:-6] == bytes([2, 0x05, 0x04, 0x03, 0x02, 0x01, 0x00])  # link id, 48-bit LE timestamp
    assert frame[-6:] == hashlib.sha256(KEY + body + frame[-13:-6]).digest()[:6]
    assert signature(KEY, body, 2, 0x0102030405) == frame[-13:]
    assert signature(WRONG_KEY, body, 2, 0x0102030405) != frame[-13:]


# ------------------------------------------------------------------------------------------ verifier


class _Local:
    def __init__(self, timestamp):
        self.timestamp = timestamp


def _frames(enc_kw, n=1, **kw):
    sink = _Sink()
    enc = _encoder(*enc_kw, sink=sink, **kw)
    for i in range(n):
        enc.command_long_send(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, float(i))
    return sink.frames


def test_verifier_classes_unsigned_bad_signature_replay():
    now = signing_timestamp(time.time())
    v = SignatureVerifier(KEY, _Local(now))
    good = _frames((1, 191), n=3, timestamp=now)
    assert v.check_frame(good[0]) == VERDICT_OK
    assert v.check_frame(good[0]) == VERDICT_REPLAY  # the same frame again
    assert v.check_frame(good[2]) == VERDICT_OK
    assert v.check_frame(good[1]) == VERDICT_REPLAY  # older than the last accepted on this stream
    # unsigned (MAVLink 2 and MAVLink 1)
    sink = _Sink()
    plain = mav2.MAVLink(sink, srcSystem=1, srcComponent=191)
    plain.command_long_send(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
    plain.command_long_send(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0, force_mavlink1=True)
    assert [v.check_frame(f) for f in sink.frames] == [VERDICT_UNSIGNED, VERDICT_UNSIGNED]
    # wrong key; and a genuine frame with one payload bit flipped and its CRC left alone
    assert v.check_frame(_frames((1, 191), timestamp=now + 100, key=WRONG_KEY)[0]) == VERDICT_BAD_SIGNATURE
    tampered = bytearray(_frames((1, 191), timestamp=now + 200)[0])
    tampered[12] ^= 0x01
    assert v.check_frame(bytes(tampered)) == VERDICT_BAD_SIGNATURE
    # the local timestamp follows accepted ones only
    assert v.local.timestamp == now + 2


def test_new_stream_may_start_at_most_a_minute_behind_the_local_timestamp():
    now = signing_timestamp(time.time())
    v = SignatureVerifier(KEY, _Local(now))
    old = _frames((1, 191), timestamp=now - NEW_STREAM_WINDOW - 1)[0]
    assert v.check_frame(old) == VERDICT_REPLAY  # recorded more than a minute ago
    recent = _frames((2, 191), timestamp=now - NEW_STREAM_WINDOW + 10)[0]
    assert v.check_frame(recent) == VERDICT_OK


def test_a_forged_frame_cannot_shut_out_the_genuine_stream():
    """A forger knows the stream (link id, sysid, compid) and writes a timestamp far in the future."""
    now = signing_timestamp(time.time())
    genuine = _frames((1, 191), n=3, timestamp=now, link_id=3)
    forged = _frames((1, 191), timestamp=now + 10**9, link_id=3, key=WRONG_KEY)[0]
    v = SignatureVerifier(KEY, _Local(now))
    assert v.check_frame(genuine[0]) == VERDICT_OK
    assert v.check_frame(forged) == VERDICT_BAD_SIGNATURE
    assert v.check_frame(genuine[1]) == VERDICT_OK  # still accepted
    # pymavlink 2.4's own check records the forged timestamp before it checks the signature: the genuine
    # stream is then refused. This is why the vehicle and the companion check in the C library's order.
    dec = _verifying_decoder()
    dec.signing.timestamp = now
    kinds = [m.get_type() for m in dec.parse_buffer(genuine[0] + forged + genuine[1])]
    if kinds == ["COMMAND_LONG", "BAD_DATA", "BAD_DATA"]:
        pass  # the known pymavlink behaviour
    else:
        assert kinds == ["COMMAND_LONG", "BAD_DATA", "COMMAND_LONG"]  # a fixed pymavlink


def test_the_companion_and_the_vehicle_check_signed_frames_alike():
    """One check per side (companion/mavlink/signing.py, sim_vehicle/fastpack.py): the same verdicts, the same
    stream and local timestamps, on one sequence of genuine, replayed, forged, old and tampered frames."""
    from companion.mavlink.signing import SignatureChecker

    now = signing_timestamp(time.time())
    genuine = _frames((1, 191), n=4, timestamp=now, link_id=3)
    other_stream = _frames((2, 191), n=2, timestamp=now - 50, link_id=3)
    tampered = bytearray(genuine[3])
    tampered[12] ^= 0x01
    sequence = [
        genuine[0], genuine[0], genuine[2], genuine[1],  # ok, replay, ok (a gap is fine), replay (older)
        _frames((1, 191), timestamp=now + 10**9, key=WRONG_KEY)[0],  # forged, far in the future
        genuine[3], bytes(tampered),  # still ok; then bad signature
        _frames((3, 191), timestamp=now - NEW_STREAM_WINDOW - 1)[0],  # a new stream, too old
        other_stream[0], other_stream[1], other_stream[0],
    ]
    vehicle = SignatureVerifier(KEY, _Local(now))
    companion = SignatureChecker(KEY, _Local(now))
    got_vehicle, got_companion = [], []
    for frame in sequence:
        got_vehicle.append(vehicle.check_frame(frame))
        got_companion.append(companion.check(frame, frame[5], frame[6]))
    assert got_companion == got_vehicle == [
        VERDICT_OK, VERDICT_REPLAY, VERDICT_OK, VERDICT_REPLAY, VERDICT_BAD_SIGNATURE, VERDICT_OK,
        VERDICT_BAD_SIGNATURE, VERDICT_REPLAY, VERDICT_OK, VERDICT_OK, VERDICT_REPLAY]
    assert companion.streams == vehicle.streams
    assert companion.local.timestamp == vehicle.local.timestamp == now + 3


class _AttitudeRecorder:
    """A link handler that records the ATTITUDE times it is given and ignores every other callback."""

    def __init__(self):
        self.att = []

    def on_attitude(self, s, w, a):
        self.att.append(s.time_boot_ms)

    def __getattr__(self, name):
        return lambda *a, **k: None


def test_companion_link_is_not_shut_out_by_a_forged_high_timestamp():
    from companion.mavlink.link import Link, LinkConfig

    port = _free_port()
    rec = _AttitudeRecorder()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, signing_key=KEY, signing_link_id=2), rec)
    link.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        now = signing_timestamp(time.time())
        good = _encoder(1, 1, link_id=1, timestamp=now)
        forger = _encoder(1, 1, link_id=1, timestamp=now + 10**9, key=WRONG_KEY)
        seq = [good.attitude_encode(100, 0, 0.1, 0, 0, 0, 0).pack(good),
               forger.attitude_encode(104, 0, 0.9, 0, 0, 0, 0).pack(forger),
               good.attitude_encode(108, 0, 0.1, 0, 0, 0, 0).pack(good)]
        sent_replay = seq[0]
        for frame in seq + [sent_replay]:
            peer.sendto(frame, ("127.0.0.1", port))
        plain = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        peer.sendto(plain.attitude_encode(112, 0, 0.9, 0, 0, 0, 0).pack(plain), ("127.0.0.1", port))
        deadline = time.monotonic() + 3.0
        while link.counters.received < 5 and time.monotonic() < deadline:
            link.poll(0.05)
        assert rec.att == [100, 108]
        assert link.counters.signing_refused == {"unsigned": 1, "bad_signature": 1, "replay": 1}
        assert link.counters.rejected_unsigned == 3  # the total refused by signing
        assert link.counters.as_dict()["signing_refused"]["bad_signature"] == 1
    finally:
        link.close()
        peer.close()


def test_companion_link_without_require_accepts_unsigned_but_never_a_forged_signature():
    from companion.mavlink.link import Link, LinkConfig

    port = _free_port()
    rec = _AttitudeRecorder()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, signing_key=KEY, require_signing=False), rec)
    link.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        plain = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        forger = _encoder(1, 1, key=WRONG_KEY)
        peer.sendto(plain.attitude_encode(100, 0, 0.1, 0, 0, 0, 0).pack(plain), ("127.0.0.1", port))
        peer.sendto(forger.attitude_encode(104, 0, 0.1, 0, 0, 0, 0).pack(forger), ("127.0.0.1", port))
        deadline = time.monotonic() + 3.0
        while link.counters.received < 2 and time.monotonic() < deadline:
            link.poll(0.05)
        assert rec.att == [100]
        assert link.counters.signing_refused == {"unsigned": 0, "bad_signature": 1, "replay": 0}
    finally:
        link.close()
        peer.close()


def test_companion_answers_only_peers_that_sent_an_authenticated_frame():
    """udpin answers every address it heard: a spoofer must not become one (nor a thousand of them)."""
    from companion.mavlink.link import Link, LinkConfig

    class Rec:
        def __getattr__(self, name):
            return lambda *a, **k: None

    port = _free_port()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, signing_key=KEY), Rec())
    link.open()
    spoofers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        plain = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        forger = _encoder(1, 1, key=WRONG_KEY)
        good = _encoder(1, 1)
        spoofers[0].sendto(plain.heartbeat_encode(2, 12, 0, 0, 3).pack(plain), ("127.0.0.1", port))
        spoofers[1].sendto(forger.heartbeat_encode(2, 12, 0, 0, 3).pack(forger), ("127.0.0.1", port))
        spoofers[2].sendto(b"\xfd\x09garbage", ("127.0.0.1", port))
        vehicle.sendto(good.heartbeat_encode(2, 12, 0, 0, 3).pack(good), ("127.0.0.1", port))
        deadline = time.monotonic() + 3.0
        while link.counters.received < 3 and time.monotonic() < deadline:
            link.poll(0.05)
        assert link.can_send and link.conn.clients == {("127.0.0.1", vehicle.getsockname()[1])}
        link.send_setpoint(0, 0.0, 0.0, 0.0, 0.3)
        vehicle.settimeout(2.0)
        assert vehicle.recvfrom(4096)[0]
        for s in spoofers:
            r, _, _ = select.select([s], [], [], 0.2)
            assert not r  # nothing was sent to a spoofer
    finally:
        link.close()
        for s in spoofers + [vehicle]:
            s.close()


# ------------------------------------------------------------------------------------------ config


def _key_file(tmp_path, text=KEY.hex(), name="vehicle.key"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_vehicle_security_config_reads_the_key_file(tmp_path):
    _key_file(tmp_path, KEY.hex().upper() + "\n")
    cfg = tmp_path / "v.yaml"
    cfg.write_text("security: {signing_key_file: vehicle.key, link_id: 4}\n")  # relative to the YAML's folder
    sec = load_vehicle_config(cfg).security
    assert sec.signing_key == KEY and sec.require_signing and sec.link_id == 4 and sec.enabled
    cfg.write_text(f"security: {{signing_key_file: {tmp_path / 'vehicle.key'}, require_signing: false}}\n")
    sec = load_vehicle_config(cfg).security
    assert sec.signing_key == KEY and not sec.require_signing
    assert not VehicleConfig().security.enabled and not load_vehicle_config(ROOT / "config/vehicle.yaml").security.enabled
    assert "signing_key" not in repr(sec) or KEY.hex() not in repr(sec)  # the secret is not printed


@pytest.mark.parametrize(
    "key_text, yaml_text, key, fragment",
    [
        (KEY.hex()[:-2], "security: {signing_key_file: vehicle.key}\n", "security.signing_key_file",
         "62 characters, not 64"),
        ("zz" * 32, "security: {signing_key_file: vehicle.key}\n", "security.signing_key_file", "not hexadecimal"),
        (KEY.hex(), "security: {signing_key_file: missing.key}\n", "security.signing_key_file",
         "cannot read the key file"),
        (KEY.hex(), "security: {signing_key_file: 7}\n", "security.signing_key_file", "must be a file path"),
        (KEY.hex(), "security: {require_signing: true}\n", "security.require_signing", "without"),
        (KEY.hex(), "security: {signing_key_file: vehicle.key, require_signing: 1}\n", "security.require_signing",
         "must be a boolean"),
        (KEY.hex(), "security: {signing_key_file: vehicle.key, link_id: 256}\n", "security.link_id", "out of range"),
        (KEY.hex(), "security: {signing_key: vehicle.key}\n", "security.signing_key", "unknown key"),
    ],
)
def test_bad_key_file_or_security_option_exits_3_with_one_line(tmp_path, capsys, key_text, yaml_text, key,
                                                               fragment):
    _key_file(tmp_path, key_text)
    cfg = tmp_path / "v.yaml"
    cfg.write_text(yaml_text)
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle_config(cfg)
    assert e.value.key == key and fragment in str(e.value)
    code = vehicle_main(["--scenario", str(SCEN_A), "--connect", "udpout:127.0.0.1:9", "--out",
                         str(tmp_path / "out"), "--config", str(cfg)])
    assert code == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(cfg) in err and key in err and "allowed" in err
    assert KEY.hex() not in err  # never the secret itself


# ------------------------------------------------------------------------------------------ vehicle, in process


class _CaptureEndpoint:
    """Stands in for the server's endpoints: keeps every datagram it would send, split into frames."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, data):
        for m in mav2.MAVLink(None).parse_buffer(bytes(data)) or ():
            self.frames.append(bytes(m._msgbuf))

    def close(self):
        pass


def _signed_server(tmp_path, require=True):
    _key_file(tmp_path)
    cfg = tmp_path / "v.yaml"
    cfg.write_text(f"security: {{signing_key_file: vehicle.key, link_id: 1, require_signing: {str(require).lower()}}}\n")
    srv = VehicleServer(load_vehicle_config(cfg), load_scenario_world(SCEN_A), [], tmp_path / "out")
    sink = _CaptureEndpoint()
    srv.endpoints = [sink]
    return srv, sink


def _decode(frames):
    parser = mav2.MAVLink(None)
    return [parser.parse_buffer(f)[0] for f in frames]


def test_vehicle_in_process_refuses_unsigned_forged_and_replayed_commands_without_an_ack(tmp_path):
    srv, sink = _signed_server(tmp_path)
    ap = srv.autopilot
    companion = _encoder(1, 191, link_id=2)
    arm = companion.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
    arm_frame = arm.pack(companion)
    plain = mav2.MAVLink(None, srcSystem=1, srcComponent=191)
    forger = _encoder(1, 191, link_id=2, key=WRONG_KEY, timestamp=companion.signing.timestamp + 10**8)

    def deliver(frame):
        parser = mav2.MAVLink(None)  # like an endpoint's: no key, the server's verifier decides
        for m in parser.parse_buffer(frame):
            srv._dispatch(m)
        srv._after_inbound()

    deliver(plain.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(plain))
    deliver(forger.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(forger))
    answers = {m.get_type() for m in _decode(sink.frames)} & {"COMMAND_ACK", "STATUSTEXT"}
    assert not ap.armed and answers == set()  # no effect and no answer at all
    deliver(arm_frame)
    assert ap.armed
    acks = [m for m in _decode(sink.frames) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result, a.target_component) for a in acks] == [(MAV_CMD_ARM_DISARM, 0, 191)]
    disarm = companion.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 0.0, 0, 0, 0, 0, 0, 0).pack(companion)
    deliver(disarm)
    assert not ap.armed
    n = sum(m.get_type() == "COMMAND_ACK" for m in _decode(sink.frames))
    deliver(arm_frame)  # the captured ARM again
    assert not ap.armed and sum(m.get_type() == "COMMAND_ACK" for m in _decode(sink.frames)) == n == 2
    c = srv.summary()
    assert (c["rejected_unsigned"], c["rejected_bad_signature"], c["rejected_replay"]) == (1, 1, 1)
    assert c["accepted_signed"] == 2 and c["signing"] == "required"
    # everything the vehicle sent is signed with its key and link id
    assert all(f[2] & 0x01 and f[-13] == 1 for f in sink.frames)


def test_vehicle_without_require_accepts_unsigned_but_refuses_forged(tmp_path):
    srv, sink = _signed_server(tmp_path, require=False)
    plain = mav2.MAVLink(None, srcSystem=1, srcComponent=191)
    forger = _encoder(1, 191, key=WRONG_KEY)
    parser = mav2.MAVLink(None)
    for m in parser.parse_buffer(forger.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
                                 .pack(forger)):
        srv._dispatch(m)
    assert not srv.autopilot.armed
    for m in parser.parse_buffer(plain.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
                                 .pack(plain)):
        srv._dispatch(m)
    assert srv.autopilot.armed
    c = srv.summary()
    assert (c["rejected_unsigned"], c["rejected_bad_signature"], c["accepted_unsigned"]) == (0, 1, 1)


def test_vehicle_signs_its_telemetry_and_keeps_its_timestamp_at_the_wall_clock(tmp_path):
    srv, sink = _signed_server(tmp_path)
    clock = [time.time() + 1000.0]
    srv.unix_clock = lambda: clock[0]
    srv._emit_period()
    first = list(sink.frames)
    ts_first = int.from_bytes(first[0][-12:-6], "little")
    assert ts_first == signing_timestamp(clock[0])
    clock[0] += 2.0
    sink.frames.clear()
    srv._emit_period()
    ts_next = int.from_bytes(sink.frames[0][-12:-6], "little")
    assert ts_next == signing_timestamp(clock[0])  # caught up with the wall clock, not ts + number of frames
    dec = _verifying_decoder()
    msgs = dec.parse_buffer(b"".join(first + sink.frames))
    types = [m.get_type() for m in msgs]
    assert "BAD_DATA" not in types and {"ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT"} <= set(types)
    assert dec.signing.goodsig_count == len(msgs)


def test_moving_obstacles_streams_are_signed_too(tmp_path):
    _key_file(tmp_path)
    cfg = tmp_path / "v.yaml"
    cfg.write_text("security: {signing_key_file: vehicle.key, link_id: 1}\n")
    srv = VehicleServer(load_vehicle_config(cfg), load_scenario_world(ROOT / "config/scenarios/c.yaml"), [],
                        tmp_path / "out")
    sink = _CaptureEndpoint()
    srv.endpoints = [sink]
    for _ in range(3):
        srv._emit_period()
    dec = _verifying_decoder()
    msgs = dec.parse_buffer(b"".join(sink.frames))
    obstacle = [m for m in msgs if m.get_srcComponent() == 196]
    assert {m.get_type() for m in obstacle} == {"HEARTBEAT", "LOCAL_POSITION_NED"}
    assert {m.get_srcSystem() for m in obstacle} == {101}
    assert dec.signing.goodsig_count == len(msgs) and "BAD_DATA" not in {m.get_type() for m in msgs}


# ------------------------------------------------------------------------------------------ processes


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Client:
    """A loopback peer of the vehicle's ``udpout`` link: hears its telemetry, answers to its address."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.vehicle_addr = None
        self.dec = _verifying_decoder()
        self.heartbeats = []
        self.acks = []
        self.datagrams = 0

    def pump(self, seconds):
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                continue
            data, addr = self.sock.recvfrom(65535)
            self.vehicle_addr = addr
            self.datagrams += 1
            for m in self.dec.parse_buffer(data) or ():
                t = m.get_type()
                if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.heartbeats.append(m)
                elif t == "COMMAND_ACK":
                    self.acks.append((m.command, m.result))

    def pump_until(self, cond, timeout_s):
        """Readiness, not a fixed wait: pump until ``cond()`` holds (False after ``timeout_s``)."""
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() >= end:
                return False
            self.pump(0.05)
        return True

    def send(self, frame):
        self.sock.sendto(frame, self.vehicle_addr)


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_vehicle_process_refuses_unsigned_forged_and_replayed_commands(tmp_path):
    _key_file(tmp_path)
    cfg = tmp_path / "v.yaml"
    cfg.write_text("security: {signing_key_file: vehicle.key, link_id: 1}\n")
    port = _free_port()
    client = _Client(port)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [os.sys.executable, "-c", "import sys; from sim_vehicle.cli import main; sys.exit(main(sys.argv[1:]))",
         "--scenario", str(SCEN_A), "--connect", f"udpout:127.0.0.1:{port}", "--out", str(out),
         "--config", str(cfg), "--log-level", "WARNING"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )
    try:
        # the vehicle's start-up can take seconds on a loaded machine: wait for its stream, not a fixed 1.5 s
        assert client.pump_until(lambda: client.heartbeats and client.dec.signing.goodsig_count > 100, 30.0)
        assert client.vehicle_addr is not None and client.heartbeats
        assert client.dec.signing.badsig_count == 0 and client.dec.signing.goodsig_count > 100

        def armed():
            return bool(client.heartbeats[-1].base_mode & 128)

        mode0 = client.heartbeats[-1].custom_mode

        companion = _encoder(1, 191, link_id=2)
        plain = mav2.MAVLink(None, srcSystem=1, srcComponent=191)
        forger = _encoder(1, 191, link_id=2, key=WRONG_KEY, timestamp=companion.signing.timestamp + 10**8)
        arm_args = (1, 1, MAV_CMD_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
        mode_args = (1, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, PX4_AUTO, PX4_AUTO_LAND, 0, 0, 0, 0)
        for args in (arm_args, mode_args):
            client.send(plain.command_long_encode(*args).pack(plain))
            client.send(forger.command_long_encode(*args).pack(forger))
        client.pump(1.2)  # more than one heartbeat period
        assert client.acks == [] and not armed() and client.heartbeats[-1].custom_mode == mode0
        captured_arm = companion.command_long_encode(*arm_args).pack(companion)
        client.send(captured_arm)
        client.pump_until(lambda: client.acks and armed(), 10.0)
        assert client.acks == [(MAV_CMD_ARM_DISARM, 0)] and armed()
        client.send(companion.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 0.0, 0, 0, 0, 0, 0, 0).pack(companion))
        client.pump_until(lambda: len(client.acks) >= 2 and not armed(), 10.0)
        assert client.acks[-1] == (MAV_CMD_ARM_DISARM, 0) and not armed()
        client.send(captured_arm)  # replayed: no effect, no ACK
        client.pump(1.2)
        assert len(client.acks) == 2 and not armed()
    finally:
        proc.send_signal(signal.SIGTERM)
        log = proc.communicate(timeout=20)[0].decode(errors="replace")
        client.sock.close()
    assert proc.returncode == 0, log
    s = json.loads((out / "truth_summary.json").read_text())
    assert (s["rejected_unsigned"], s["rejected_bad_signature"], s["rejected_replay"]) == (2, 2, 1)
    assert s["accepted_signed"] == 2 and s["mode_changes"] == 0 and not s["final_armed"]
    assert "refused a replay frame" in log and "refused a bad signature frame" in log


# ------------------------------------------------------------------------------------------ end to end


def _signed_configs(tmp_path):
    (tmp_path / "link.key").write_text(KEY.hex() + "\n")
    comp = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    comp["link"]["signing"] = {"key_file": "link.key", "link_id": 2, "require": True}
    cpath = tmp_path / "companion.yaml"
    cpath.write_text(yaml.safe_dump(comp))
    vpath = tmp_path / "vehicle.yaml"
    vpath.write_text("security:\n  signing_key_file: link.key\n  link_id: 1\n  require_signing: true\n")
    return cpath, vpath


def _udp_port_bound(port):
    with open("/proc/net/udp") as fh:
        return any(line.split()[1].upper() == f"0100007F:{port:04X}" for line in list(fh)[1:])


class _Spoofer(threading.Thread):
    """Overhears a genuine ground station (it holds the key and listens on the vehicle's ground-station port)
    until the mission is well under way, then sends, from its own socket, the companion fake telemetry and
    the vehicle disarm / mode / setpoint commands: unsigned, signed with a wrong key (with far-future
    timestamps, to try to shut the genuine streams out), and replays of genuine signed frames (the vehicle's
    telemetry it overheard, a command signed with the right key in an earlier session)."""

    ROUNDS = 5

    def __init__(self, companion_port, gcs_port, old_signed_disarm):
        super().__init__(daemon=True)
        self.companion = ("127.0.0.1", companion_port)
        self.gcs = ("127.0.0.1", gcs_port)
        self.old_signed_disarm = old_signed_disarm
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the attacker's
        self.sock.bind(("127.0.0.1", 0))
        self.tap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the genuine ground station's
        self.tap.bind(("127.0.0.1", 0))
        self.attacker_received = 0
        self.sent = {"vehicle": {"unsigned": 0, "bad_signature": 0, "replay": 0},
                     "companion": {"unsigned": 0, "bad_signature": 0, "replay": 0}}
        self.attacked_at_ms = None
        self.error = None
        self.stop = threading.Event()

    def _to(self, who, kind, frame):
        self.sock.sendto(frame, self.companion if who == "companion" else self.gcs)
        self.sent[who][kind] += 1

    def run(self):
        try:
            self._run()
        except Exception as exc:  # reported by the test
            self.error = exc

    def _run(self):
        plain_v = mav2.MAVLink(None, srcSystem=1, srcComponent=1)  # pretends to be the vehicle
        plain_c = mav2.MAVLink(None, srcSystem=1, srcComponent=191)  # pretends to be the companion
        now = signing_timestamp(time.time())
        forged_v = _encoder(1, 1, key=WRONG_KEY, link_id=1, timestamp=now + 10**9)
        forged_c = _encoder(1, 191, key=WRONG_KEY, link_id=2, timestamp=now + 10**9)
        # The ground station's signed heartbeat makes the vehicle's udpin endpoint send to it, once the vehicle
        # has bound that port (read from /proc, so that we never race it for the port).
        deadline = time.monotonic() + 30.0
        while not _udp_port_bound(self.gcs[1]):
            if self.stop.is_set() or time.monotonic() > deadline:
                raise AssertionError("the vehicle never bound its ground-station port")
            time.sleep(0.02)
        gcs = _encoder(255, 190, link_id=5)
        self.tap.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), self.gcs)
        parser = mav2.MAVLink(None)
        captured, last_ms, offboard = [], 0, False
        deadline = time.monotonic() + 60.0
        while not self.stop.is_set() and time.monotonic() < deadline:
            r, _, _ = select.select([self.tap], [], [], 0.05)
            if not r:
                continue
            data, addr = self.tap.recvfrom(65535)
            for m in parser.parse_buffer(data) or ():
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    offboard = offboard or m.custom_mode == PX4_OFFBOARD
                elif m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                    last_ms = m.time_boot_ms
                    captured.append(bytes(m._msgbuf))
            if offboard and len(captured) > 400:  # well into the mission
                break
        assert offboard and captured, "the spoofer never saw the mission start"
        self.attacked_at_ms = last_ms
        for i in range(self.ROUNDS):
            t_ms = last_ms + 4 * (i + 1)
            # fake telemetry for the companion: 10 m off, nose up 60 degrees
            for enc, kind in ((plain_v, "unsigned"), (forged_v, "bad_signature")):
                self._to("companion", kind, enc.local_position_ned_encode(t_ms, 10.0, 0, -10.0, 5, 0, 0).pack(enc))
                self._to("companion", kind, enc.attitude_encode(t_ms, 0, 1.05, 0, 0, 3.0, 0).pack(enc))
            self._to("companion", "replay", captured[-1 - i])
            self._to("companion", "replay", captured[10 + i])
            # commands for the vehicle, in the companion's name: force-disarm in flight, LAND, motors off
            for enc, kind in ((plain_c, "unsigned"), (forged_c, "bad_signature")):
                self._to("vehicle", kind, enc.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0,
                                                                  0, 0).pack(enc))
                self._to("vehicle", kind, enc.command_long_encode(1, 1, MAV_CMD_DO_SET_MODE, 0, 1.0, PX4_AUTO,
                                                                  PX4_AUTO_LAND, 0, 0, 0, 0).pack(enc))
                self._to("vehicle", kind, enc.set_attitude_target_encode(t_ms, 1, 1, 128, [1, 0, 0, 0], 0, 5.0, 0,
                                                                         0.0).pack(enc))
            self._to("vehicle", "replay", self.old_signed_disarm)
            time.sleep(0.01)
        # Neither side answers the attacker: it never sent an authenticated frame.
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if r:
                self.sock.recvfrom(65535)
                self.attacker_received += 1


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_signed_flight_of_scenario_a_and_a_spoofer_that_changes_nothing(tmp_path):
    from companion.config import load_scenario
    from companion.lab.demo import DemoOptions, run_demo

    cpath, vpath = _signed_configs(tmp_path)
    sc = load_scenario(SCEN_A)

    def fly(name, spoof):
        port, gcs = _free_port(), _free_port()
        # a force-disarm genuinely signed with the key, recorded "in an earlier session": the companion's
        # stream has newer timestamps by the time it is replayed
        old = _encoder(1, 191, link_id=2, timestamp=signing_timestamp(time.time()) - 100)
        old_disarm = old.command_long_encode(1, 1, MAV_CMD_ARM_DISARM, 0, 0.0, 21196.0, 0, 0, 0, 0, 0).pack(old)
        spoofer = _Spoofer(port, gcs, old_disarm) if spoof else None
        if spoofer:
            spoofer.start()
        try:
            res = run_demo(DemoOptions(scenario_path=SCEN_A, out_dir=tmp_path / name, port=port, timeout_s=120,
                                       companion_config=cpath, vehicle_config=vpath,
                                       extra_vehicle_args=["--gcs", f"udpin:127.0.0.1:{gcs}"]), sc)
        finally:
            if spoofer:
                spoofer.stop.set()
                spoofer.join(5)
                spoofer.sock.close()
                spoofer.tap.close()
        assert res.companion_exit == 0 and res.vehicle_exit == 0
        comp = json.loads((tmp_path / name / "companion" / "summary.json").read_text())
        return res.summary, res.summary["vehicle"], comp, spoofer

    s0, v0, c0, _ = fly("clean", spoof=False)
    s1, v1, c1, spoofer = fly("spoofed", spoof=True)
    assert spoofer.error is None, spoofer.error

    for s, v in ((s0, v0), (s1, v1)):
        assert v["signing"] == "required" and v["accepted_signed"] > 1000
        assert s["min_clearance_m"] > 0.0 and not s["collided"]
        assert v["failsafes"] == 0 and v["rejected_setpoints"] == 0
    assert (v0["rejected_unsigned"], v0["rejected_bad_signature"], v0["rejected_replay"]) == (0, 0, 0)
    assert c0["link"]["signing_refused"] == {"unsigned": 0, "bad_signature": 0, "replay": 0}
    # the spoofer's frames are each refused, and counted by class, on the side it attacked
    sv, sc_ = spoofer.sent["vehicle"], spoofer.sent["companion"]
    assert sv["unsigned"] > 10 and sv["bad_signature"] > 10 and sv["replay"] == _Spoofer.ROUNDS
    assert (v1["rejected_unsigned"], v1["rejected_bad_signature"], v1["rejected_replay"]) == (
        sv["unsigned"], sv["bad_signature"], sv["replay"])
    assert c1["link"]["signing_refused"] == sc_
    assert spoofer.attacked_at_ms is not None and spoofer.attacker_received == 0
    # and nothing it sent had an effect: the same modes, arming and the same flight, to the metre
    for key in ("mode_changes", "failsafes", "final_mode", "final_armed", "collided"):
        assert v1[key] == v0[key], key
    assert v1["duration_s"] >= sc.duration_s and v0["duration_s"] >= sc.duration_s  # flown to the end
    # Two clean lockstep flights of (a) differ by up to ~3e-5 m in minimum clearance (measured: the handshake,
    # and so the mission's time_boot_ms, depends on the wall clock). 1 mm is far above that spread. That no
    # spoofed frame took effect is shown exactly above: each one is counted as refused, in its class.
    assert s1["min_clearance_m"] == pytest.approx(s0["min_clearance_m"], abs=1e-3)
    assert s1["final_error_m"] == pytest.approx(s0["final_error_m"], abs=1e-3)
    print(f"\nsigned flight (a): min clearance {s0['min_clearance_m']:.4f} m clean, {s1['min_clearance_m']:.4f} m "
          f"spoofed; vehicle refused {sv}; companion refused {c1['link']['signing_refused']}; "
          f"wall {s0['wall_time_s']:.1f} s / {s1['wall_time_s']:.1f} s")
