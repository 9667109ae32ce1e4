"""The link owner over a real loopback UDP socket: who is accepted, what is dropped, what is sent."""

from __future__ import annotations

import dataclasses
import math
import socket
import time
from pathlib import Path

import pytest

from companion.mavlink.link import Link, LinkConfig
from pymavlink.dialects.v20 import common as mav2


class Recorder:
    def __init__(self):
        self.pos, self.att, self.obs, self.hb, self.acks, self.texts = [], [], [], [], [], []
        self.skipped = []

    def on_heartbeat(self, hb, wall_s):
        self.hb.append(hb)

    def on_position(self, s, wall_s):
        self.pos.append(s)

    def on_attitude(self, s, wall_s, arrival_ns):
        self.att.append((s, arrival_ns))

    def on_obstacle(self, sysid, s, wall_s):
        self.obs.append((sysid, s))

    def on_command_ack(self, command, result):
        self.acks.append((command, result))

    def on_statustext(self, severity, text):
        self.texts.append(text)

    def on_telemetry_skipped(self, msg_id, t_ms, wall_s):
        self.skipped.append((msg_id, t_ms))


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A raw UDP peer that encodes MAVLink 2 frames as any (sysid, compid) it likes."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.dest = ("127.0.0.1", port)

    def send(self, sysid: int, compid: int, make) -> None:
        enc = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.sock.sendto(make(enc).pack(enc), self.dest)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def recv_all(self, timeout_s: float = 0.5) -> list:
        dec = mav2.MAVLink(None)
        dec.robust_parsing = True
        out = []
        self.sock.settimeout(timeout_s)
        try:
            while True:
                data, _ = self.sock.recvfrom(4096)
                out += dec.parse_buffer(data) or []
        except socket.timeout:
            pass
        return out


@pytest.fixture
def link_and_peer():
    port = _free_port()
    rec = Recorder()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, obstacle_sysids=(101,)), rec)
    link.open()
    peer = Peer(port)
    yield link, peer, rec
    link.close()
    peer.sock.close()


def _pump(link, n=20):
    for _ in range(n):
        link.poll(0.01)


def test_accepts_only_the_target_and_configured_obstacles(link_and_peer):
    link, peer, rec = link_and_peer
    att = lambda e: e.attitude_encode(100, 0.0, -0.1, 0.0, 0.0, 0.2, 0.0)  # noqa: E731
    lpn = lambda e: e.local_position_ned_encode(100, 1.0, 0.0, -2.0, 0.5, 0.0, -0.5)  # noqa: E731
    peer.send(1, 1, att)
    peer.send(1, 1, lpn)
    peer.send(2, 1, att)  # another vehicle
    peer.send(1, 2, att)  # another component of ours
    peer.send(101, 196, lpn)  # configured obstacle
    peer.send(102, 196, lpn)  # unconfigured obstacle sysid
    peer.send(101, 1, lpn)  # right sysid, wrong compid
    peer.send(101, 196, att)  # an obstacle's ATTITUDE: not used
    _pump(link)
    assert len(rec.att) == 1 and len(rec.pos) == 1
    assert rec.att[0][0].theta_rad == pytest.approx(0.1) and rec.pos[0].y_m == 2.0 and rec.pos[0].vy_m_s == 0.5
    assert [s for s, _ in rec.obs] == [101]
    c = link.counters
    assert c.rejected_source == 4 and c.ignored_type == 1 and c.accepted == 3


def test_non_finite_fields_and_garbage_are_counted_and_dropped(link_and_peer):
    # Each is read in a poll of its own: of several telemetry datagrams of one kind in one poll only the newest
    # is decoded (test_a_backlog_of_telemetry_is_read_but_only_the_newest_of_each_kind_decoded).
    link, peer, rec = link_and_peer
    peer.send(1, 1, lambda e: e.attitude_encode(100, 0.0, math.nan, 0.0, 0.0, 0.2, 0.0))
    _pump(link, 5)
    peer.send(1, 1, lambda e: e.local_position_ned_encode(100, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0))
    peer.send(101, 196, lambda e: e.local_position_ned_encode(100, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0))
    # A frame with a broken checksum, and plain garbage.
    enc = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytearray(enc.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc))
    frame[-1] ^= 0xFF
    peer.raw(bytes(frame))
    _pump(link, 5)
    peer.raw(b"\x00\x01garbage\xfd\x03")
    peer.send(1, 1, lambda e: e.attitude_encode(104, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # still works after
    _pump(link)
    assert rec.pos == [] and rec.obs == []
    assert len(rec.att) == 1 and rec.att[0][0].time_boot_ms == 104
    assert link.counters.rejected_invalid == 3
    assert link.counters.bad_frames >= 2


def test_sends_heartbeat_as_onboard_controller_and_setpoints_with_type_mask_128(link_and_peer):
    link, peer, rec = link_and_peer
    assert not link.can_send  # udpin: nothing to send to before the peer is heard
    peer.send(1, 1, lambda e: e.heartbeat_encode(2, 12, 1, 0, 3))
    _pump(link, 5)
    assert link.can_send and len(rec.hb) == 1 and rec.hb[0].autopilot == 12
    link.send_setpoint(1234, 0.0, 0.5, 0.0, 0.25)
    with pytest.raises(ValueError):
        link.send_setpoint(1238, 0.0, math.nan, 0.0, 0.25)
    with pytest.raises(ValueError):
        link.send_setpoint(1238, 0.0, 0.0, 0.0, 1.5)
    got = peer.recv_all()
    hbs = [m for m in got if m.get_type() == "HEARTBEAT"]
    sps = [m for m in got if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert hbs and hbs[0].type == 18 and hbs[0].autopilot == 8
    assert hbs[0].get_srcComponent() == 191 and hbs[0].get_srcSystem() == 1
    assert len(sps) == 1
    sp = sps[0]
    assert (sp.time_boot_ms, sp.type_mask, sp.target_system, sp.target_component) == (1234, 128, 1, 1)
    assert sp.body_pitch_rate == pytest.approx(0.5) and sp.thrust == pytest.approx(0.25)
    assert sp.body_roll_rate == 0.0 and sp.body_yaw_rate == 0.0


def test_only_acks_addressed_to_us_count(link_and_peer):
    link, peer, rec = link_and_peer
    peer.send(1, 1, lambda e: e.command_ack_encode(400, 0, 0, 0, 1, 191))
    peer.send(1, 1, lambda e: e.command_ack_encode(176, 2, 0, 0, 255, 190))  # for a ground station
    _pump(link)
    assert rec.acks == [(400, 0)]


def test_several_messages_in_one_datagram_are_all_dispatched(link_and_peer):
    link, peer, rec = link_and_peer
    enc = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    blob = b"".join(
        enc.attitude_encode(100 + 4 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc) for k in range(5)
    )
    peer.raw(blob)
    _pump(link)
    assert [s.time_boot_ms for s, _ in rec.att] == [100, 104, 108, 112, 116]


def test_unused_attitude_quaternion_is_counted_not_decoded_and_does_not_disturb_the_rest(link_and_peer):
    link, peer, rec = link_and_peer
    peer.send(1, 1, lambda e: e.attitude_quaternion_encode(100, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    peer.send(1, 1, lambda e: e.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    _pump(link)
    assert len(rec.att) == 1
    assert link.counters.ignored_type == 1 and link.counters.bad_frames == 0


def test_busy_poll_option_still_dispatches_and_times_out():
    port = _free_port()
    rec = Recorder()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, spin_s=0.002), rec)
    link.open()
    peer = Peer(port)
    try:
        assert link.poll(0.01) == 0  # nothing there: spins, then sleeps out the rest
        peer.send(1, 1, lambda e: e.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        _pump(link, 5)
        assert len(rec.att) == 1
        # arrival is the kernel's receive timestamp, on the now_ns() clock, and never after the read
        from companion.mavlink.link import now_ns

        assert 0 < now_ns() - rec.att[0][1] < 5e9
    finally:
        link.close()
        peer.sock.close()


KEY = bytes(range(32))


def _signed_encoder(sysid, compid, key=KEY, link_id=3, timestamp=None):
    enc = mav2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.signing.secret_key = key
    enc.signing.sign_outgoing = True
    enc.signing.link_id = link_id
    enc.signing.timestamp = timestamp if timestamp is not None else int((time.time() - 1420070400) * 1e5)
    return enc


def test_signing_required_accepts_signed_refuses_unsigned_wrong_key_and_replays():
    port = _free_port()
    rec = Recorder()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1, signing_key=KEY, signing_link_id=1), rec)
    link.open()
    peer = Peer(port)
    try:
        good = _signed_encoder(1, 1)
        frame = good.attitude_encode(100, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0).pack(good)
        peer.raw(frame)
        _pump(link, 5)
        assert [s.time_boot_ms for s, _ in rec.att] == [100]
        peer.raw(frame)  # the same signed frame again: a replay (its timestamp is not newer)
        peer.send(1, 1, lambda e: e.attitude_encode(104, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0))  # unsigned
        bad = _signed_encoder(1, 1, key=bytes(32), link_id=4)  # wrong key
        peer.raw(bad.attitude_encode(108, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0).pack(bad))
        peer.raw(good.attitude_encode(112, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0).pack(good))  # fresh and signed
        _pump(link, 10)
        assert [s.time_boot_ms for s, _ in rec.att] == [100, 112]
        assert link.counters.rejected_unsigned == 3 and link.counters.bad_frames == 0
        # What the companion sends is signed with the same key: a verifying peer accepts it.
        link.send_setpoint(112, 0.0, 0.0, 0.0, 0.3)
        dec = mav2.MAVLink(None)
        dec.signing.secret_key = KEY
        dec.signing.timestamp = 0
        data, _ = peer.sock.recvfrom(4096)
        while data[0:1] == b"\xfd" and data[7] == 0:  # skip our heartbeat(s), look for the setpoint
            data, _ = peer.sock.recvfrom(4096)
        msgs = dec.parse_buffer(data)
        assert msgs and msgs[0].get_type() == "SET_ATTITUDE_TARGET" and data[2] & 0x01  # signed flag
        assert dec.signing.goodsig_count == 1
    finally:
        link.close()
        peer.sock.close()


def test_signing_key_file_is_validated(tmp_path):
    import yaml

    from companion.config.companion import load_companion_config
    from companion.config.errors import ConfigError

    root = Path(__file__).resolve().parents[1]
    data = yaml.safe_load((root / "config" / "companion.yaml").read_text())
    (tmp_path / "key.hex").write_text(KEY.hex() + "\n")
    data["link"]["signing"] = {"key_file": "key.hex", "link_id": 2, "require": True}
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    c = load_companion_config(p)
    assert c.link.signing_key == KEY and c.link.signing_link_id == 2 and c.link.require_signing
    (tmp_path / "key.hex").write_text("abcd")
    with pytest.raises(ConfigError, match="link.signing.key_file.*64 hexadecimal"):
        load_companion_config(p)


def test_unknown_message_ids_are_counted_as_bad_frames(link_and_peer):
    link, peer, rec = link_and_peer
    import struct

    # a well-framed MAVLink 2 message from the target whose id (60123) is not in the dialect
    payload = b"\x01\x02\x03\x04"
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 1, 1, 60123 & 0xFFFF, 60123 >> 16)
    peer.raw(header + payload + b"\x00\x00")
    _pump(link)
    c = link.counters
    assert c.bad_frames == 1 and c.rejected_source == 0 and c.accepted == 0


def _frames(sysid=1, compid=1):
    from pymavlink.dialects.v20 import common

    enc = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    lpn = common.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3).pack(enc)
    attq = common.MAVLink_attitude_quaternion_message(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)
    att = common.MAVLink_attitude_message(1000, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0).pack(enc)
    return bytes(lpn), bytes(attq), bytes(att)


def test_unread_frames_are_cut_out_of_a_multi_frame_datagram_before_decoding():
    """The vehicle sends LOCAL_POSITION_NED + ATTITUDE_QUATERNION + ATTITUDE in one datagram: the quaternion is
    cut from its header, without decoding; so are frames of other senders, v1 frames and a broken tail."""
    from pymavlink.dialects.v20 import common

    from companion.mavlink.link import TARGET_MSG_IDS, ScreenCounts, screen_datagram

    lpn, attq, att = _frames()
    c = ScreenCounts()
    out = screen_datagram(lpn + attq + att, (1, 1), TARGET_MSG_IDS, frozenset({101}), c)
    assert out == lpn + att and (c.unused, c.total) == (1, 1)
    dec = common.MAVLink(None)
    assert [m.get_type() for m in dec.parse_buffer(out)] == ["LOCAL_POSITION_NED", "ATTITUDE"]
    c = ScreenCounts()
    assert screen_datagram(attq, (1, 1), TARGET_MSG_IDS, frozenset(), c) == b"" and c.unused == 1
    clean = lpn + att
    assert screen_datagram(clean, (1, 1), TARGET_MSG_IDS, frozenset(), ScreenCounts()) is clean  # nothing cut
    # another sender's frames; an obstacle's position kept, its attitude not
    olpn, _, oatt = _frames(101, 196)
    other, _, _ = _frames(2, 1)
    c = ScreenCounts()
    out = screen_datagram(other + olpn + oatt + att, (1, 1), TARGET_MSG_IDS, frozenset({101}), c)
    assert out == olpn + att and (c.source, c.unused) == (1, 1)
    # a MAVLink 1 frame of the target is refused; junk after a good frame ends the datagram
    v1 = bytes([0xFE, 1, 0, 1, 1, 0, 0x42, 0x00, 0x00])
    c = ScreenCounts()
    assert screen_datagram(v1 + att + b"junk-bytes-here", (1, 1), TARGET_MSG_IDS, frozenset(), c) == att
    assert (c.v1, c.broken) == (1, 1)
    c = ScreenCounts()
    assert screen_datagram(att[:-3], (1, 1), TARGET_MSG_IDS, frozenset(), c) == b"" and c.broken == 1


def test_a_mavlink1_heartbeat_and_command_of_the_target_are_refused_and_counted(link_and_peer):
    from pymavlink.dialects.v10 import common as mav1

    link, peer, rec = link_and_peer
    enc = mav1.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.raw(bytes(enc.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(enc)))
    peer.raw(bytes(enc.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)))
    peer.send(1, 1, lambda e: e.attitude_encode(104, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    _pump(link)
    assert rec.hb == [] and [s.time_boot_ms for s, _ in rec.att] == [104]
    assert link.counters.rejected_v1 == 2 and link.counters.accepted == 1


def test_a_poll_reads_at_most_its_budget_and_the_rest_on_the_next_polls(link_and_peer):
    """A backlog (here 100 junk datagrams, then one ATTITUDE) is read over several polls of at most
    read_budget_datagrams each, so that the loop gets to answer between them; nothing is lost."""
    link, peer, rec = link_and_peer
    link.config = dataclasses.replace(link.config, read_budget_s=10.0, read_budget_datagrams=16)  # count decides
    other, _, _ = _frames(7, 1)
    for _ in range(100):
        peer.raw(other)
    peer.send(1, 1, lambda e: e.attitude_encode(104, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    deadline = time.monotonic() + 10.0
    while not link.counters.rejected_source and time.monotonic() < deadline:
        link.poll(0.05)
    assert link.counters.rejected_source == 16 and rec.att == [] and link.counters.polls_cut == 1
    polls = 1
    while not rec.att and time.monotonic() < deadline:
        link.poll(0.05)
        polls += 1
    assert [s.time_boot_ms for s, _ in rec.att] == [104] and link.counters.rejected_source == 100
    assert polls == 7 and link.counters.polls_cut == 6  # 101 datagrams: 6 full polls of 16, then 5


def test_a_backlog_of_telemetry_is_read_but_only_the_newest_of_each_kind_decoded(link_and_peer):
    """Ten periods waiting, position and attitude in separate datagrams (as PX4 sends them), a HEARTBEAT in
    between: one poll decodes the heartbeat and the newest position and attitude only."""
    link, peer, rec = link_and_peer
    link.config = dataclasses.replace(link.config, read_budget_s=10.0)  # one poll reads all (a loaded machine)
    for k in range(10):
        peer.send(1, 1, lambda e, k=k: e.local_position_ned_encode(100 + 4 * k, 1.0, 0.0, -2.0, 0.0, 0.0, 0.0))
        peer.send(1, 1, lambda e, k=k: e.attitude_encode(100 + 4 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if k == 3:
            peer.send(1, 1, lambda e: e.heartbeat_encode(2, 12, 1, 0, 3))
    deadline = time.monotonic() + 10.0
    while not rec.att and time.monotonic() < deadline:
        link.poll(0.05)
    assert [s.time_boot_ms for s in rec.pos] == [136] and [s.time_boot_ms for s, _ in rec.att] == [136]
    assert len(rec.hb) == 1 and link.counters.stale_datagrams == 18
    # the skipped samples are reported (for stream rates), with their ids and times, never as samples
    assert sorted(rec.skipped) == sorted([(32, 100 + 4 * k) for k in range(9)] + [(30, 100 + 4 * k) for k in range(9)])


def test_the_udp_receive_buffer_is_enlarged(link_and_peer):
    link, peer, rec = link_and_peer
    import os

    got = link.conn.port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert got == link.receive_buffer_bytes
    if os.geteuid() == 0:  # SO_RCVBUFFORCE: the kernel grants (and reports twice) what was asked
        assert got >= link.config.receive_buffer_bytes


def test_a_backlog_of_batched_vehicle_and_obstacle_telemetry_decodes_the_newest_batch(link_and_peer):
    """The bundled vehicle sends each period as one datagram: obstacle position, own position, attitude."""
    link, peer, rec = link_and_peer
    link.config = dataclasses.replace(link.config, read_budget_s=10.0)  # one poll reads all (a loaded machine)
    enc, obs = mav2.MAVLink(None, srcSystem=1, srcComponent=1), mav2.MAVLink(None, srcSystem=101, srcComponent=196)
    for k in range(6):
        t = 100 + 4 * k
        peer.raw(bytes(obs.local_position_ned_encode(t, 5.0, 0.0, -2.0, 0.0, 0.0, 0.0).pack(obs))
                 + bytes(enc.local_position_ned_encode(t, 1.0, 0.0, -2.0, 0.0, 0.0, 0.0).pack(enc))
                 + bytes(enc.attitude_encode(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc)))
    deadline = time.monotonic() + 10.0
    while not rec.att and time.monotonic() < deadline:
        link.poll(0.05)
    assert [s.time_boot_ms for _, s in rec.obs] == [120] and [s.time_boot_ms for s, _ in rec.att] == [120]
    assert link.counters.stale_datagrams == 5
    # only the vehicle's skipped samples are reported (5 periods x position and attitude)
    assert len(rec.skipped) == 10 and {m for m, _ in rec.skipped} == {30, 32}


def _raw_v2(msg_id: int, payload: bytes, sysid: int = 1, compid: int = 1, seq: int = 0) -> bytes:
    """A MAVLink 2 frame of an id our dialect does not define (the checksum cannot matter: without the
    dialect's crc_extra nobody can check it)."""
    hdr = bytes([0xFD, len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
    return hdr + payload + b"\x00\x00"


def test_autopilot_dialect_messages_are_ignored_not_bad_frames(link_and_peer):
    """PX4's LINK_NODE_STATUS (8), EVENT (410), CURRENT_MODE (436), ... that pymavlink's common dialect does not
    define: ignored by id, alone in a datagram (cut before decoding) and when decoded as UNKNOWN (a datagram
    the cut leaves whole, e.g. signed frames)."""
    from pymavlink.dialects.v20 import common

    link, peer, rec = link_and_peer
    enc = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    for mid in (8, 380, 410, 411, 436):
        peer.raw(_raw_v2(mid, bytes(range(7))))
    peer.raw(enc.attitude_encode(100, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(enc))
    _pump(link)
    assert link.counters.bad_frames == 0 and link.counters.ignored_type == 5
    assert len(rec.att) == 1
    for mid in (8, 436):
        link._dispatch(common.MAVLink_unknown(mid, bytearray(_raw_v2(mid, bytes(3)))), 0)
    assert link.counters.bad_frames == 0 and link.counters.ignored_type == 7
    # an id outside the known set is still a bad frame: the rule can fail
    peer.raw(_raw_v2(60001, bytes(5)))
    _pump(link)
    assert link.counters.bad_frames == 1


def test_estimator_status_accuracy_reaches_a_handler_that_wants_it():
    class WithAccuracy(Recorder):
        def __init__(self):
            super().__init__()
            self.acc = []

        def on_estimator_status(self, h, v):
            self.acc.append((h, v))

    port = _free_port()
    rec = WithAccuracy()
    link = Link(LinkConfig(f"udpin:127.0.0.1:{port}", 1, 191, 1, 1), rec)
    link.open()
    peer = Peer(port)
    try:
        peer.send(1, 1, lambda e: e.estimator_status_encode(0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.45, 0.6))
        peer.send(1, 1, lambda e: e.estimator_status_encode(0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, float("nan"), 0.6))
        peer.send(1, 1, lambda e: e.estimator_status_encode(0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, -1.0, 0.6))
        peer.send(7, 1, lambda e: e.estimator_status_encode(0, 0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 9.0, 9.0))  # not ours
        _pump(link)
        assert rec.acc == [(pytest.approx(0.45), pytest.approx(0.6))]
        assert link.counters.rejected_invalid == 2 and link.counters.rejected_source == 1
    finally:
        link.close()
        peer.sock.close()
