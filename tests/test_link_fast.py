"""The link's fast path (companion/mavlink/link.py): the telemetry decoded and the setpoint encoded without
pymavlink's generic codec must give pymavlink's values and bytes, and anything unusual must still go through
pymavlink's decoder (judged and counted as before)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as MAV

from companion.lab.inproc import memory_pair
from companion.mavlink import link as L
from companion.mavlink.link import Link, LinkConfig, fast_decode, fast_set_attitude_target

pytestmark = pytest.mark.skipif(L._MCRF4XX is None or not L._FAST_SPECS or not L._SAT_FAST,
                                reason="fastcrc not installed: the link uses pymavlink's codec only")


class _File:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


def _f32(rng):
    # float32 values, with exact zeros often (MAVLink 2 truncates a payload's trailing zero bytes)
    return [0.0 if rng.random() < 0.3 else float(np.float32(rng.normal(0.0, 3.0))) for _ in range(6)]


def test_fast_decode_gives_pymavlink_s_values_for_every_field():
    rng = np.random.default_rng(5)
    enc = MAV.MAVLink(_File(), srcSystem=1, srcComponent=1)
    for k in range(300):
        t = int(rng.integers(0, 2**32 - 1)) if k % 7 else 0
        a, p = _f32(rng), _f32(rng)
        if k % 5 == 0:
            a[-3:] = [0.0, 0.0, 0.0]  # a long run of trailing zeros
        enc.attitude_send(t, *a)
        enc.local_position_ned_send(t, *p)
        frames = enc.file.frames[-2:]
        data = frames[1] + frames[0] if k % 2 else frames[0] + frames[1]
        ref = MAV.MAVLink(None).parse_buffer(data)
        got = fast_decode(data)
        assert got is not None and len(got) == len(ref) == 2
        for g, r in zip(got, ref):
            assert g.get_type() == r.get_type()
            assert (g.get_srcSystem(), g.get_srcComponent()) == (r.get_srcSystem(), r.get_srcComponent())
            for name in r.fieldnames:
                assert struct.pack("<d", getattr(g, name)) == struct.pack("<d", float(getattr(r, name))), name
                assert type(getattr(g, name)) is type(getattr(r, name)), name


def test_fast_decode_leaves_anything_unusual_to_pymavlink():
    enc = MAV.MAVLink(_File(), srcSystem=1, srcComponent=1)
    enc.attitude_send(10, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    att = enc.file.frames[-1]
    enc.attitude_quaternion_send(10, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    quat = enc.file.frames[-1]
    bad_crc = att[:-1] + bytes([att[-1] ^ 1])
    flagged = att[:2] + b"\x01" + att[3:]  # the signed flag: a signature block would follow
    bad_payload = att[:12] + bytes([att[12] ^ 0x40]) + att[13:]
    for data in (bad_crc, flagged, bad_payload, att[:-1], att + att[:5], quat, att + quat, b"", b"\xfd"):
        assert fast_decode(data) in (None, ()), data
    assert fast_decode(b"") == ()
    assert fast_decode(att + att) is not None


def test_the_fast_setpoint_is_pymavlink_s_bytes_and_advances_its_sequence():
    rng = np.random.default_rng(9)
    ref = MAV.MAVLink(_File(), srcSystem=255, srcComponent=191)
    ours = MAV.MAVLink(_File(), srcSystem=255, srcComponent=191)
    for k in range(600):  # past the sequence's wrap at 256
        t = int(rng.integers(0, 2**32 - 1))
        rates = [0.0 if rng.random() < 0.3 else float(rng.normal(0.0, 2.0)) for _ in range(3)]
        thrust = 0.0 if k % 11 == 0 else float(rng.uniform(0.0, 1.0))
        q = (1.0, 0.0, 0.0, 0.0) if k % 3 else tuple(float(v) for v in rng.normal(size=4))
        ref.set_attitude_target_send(t, 1, 1, 128, q, *rates, thrust)
        frame = fast_set_attitude_target(ours, t, 1, 1, 128, q, *rates, thrust)
        assert frame == ref.file.frames[-1] == ours.file.frames[-1]
        assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == (
            ref.seq, ref.total_packets_sent, ref.total_bytes_sent)


def _link():
    comp, veh = memory_pair()

    class H:
        def __init__(self):
            self.att, self.pos, self.obs = [], [], []

        def on_heartbeat(self, hb, wall_s):
            pass

        def on_position(self, sample, wall_s):
            self.pos.append(sample)

        def on_attitude(self, sample, wall_s, arrival_ns):
            self.att.append(sample)

        def on_obstacle(self, sysid, sample, wall_s):
            self.obs.append((sysid, sample))

        def on_command_ack(self, command, result):
            pass

        def on_statustext(self, severity, text):
            pass

    h = H()
    link = Link(LinkConfig(connect="unused", source_system=255, source_component=191, target_system=1,
                           target_component=1, obstacle_sysids=(42,)), h, transport=comp)
    link.open()
    return link, h, veh


def test_the_link_hands_the_same_samples_on_either_path_and_counts_a_broken_frame():
    vehicle = MAV.MAVLink(_File(), srcSystem=1, srcComponent=1)
    obstacle = MAV.MAVLink(_File(), srcSystem=42, srcComponent=196)
    vehicle.local_position_ned_send(40, 1.0, 2.0, -3.0, 0.5, -0.5, 0.0)
    obstacle.local_position_ned_send(40, 3.0, 3.0, 0.0, 0.1, 0.0, 0.0)
    vehicle.attitude_send(40, 0.01, -1.2, 0.02, 0.1, -0.3, 0.0)
    datagram = obstacle.file.frames[-1] + vehicle.file.frames[-2] + vehicle.file.frames[-1]
    broken = datagram[:-1] + bytes([datagram[-1] ^ 0xFF])  # the ATTITUDE's CRC
    samples = []
    for use_fast in (True, False):
        link, h, veh = _link()
        if not use_fast:
            link_fast, L._FAST_SPECS = L._FAST_SPECS, {}
        try:
            veh.send(datagram)
            assert link.poll(1.0) == 3
        finally:
            if not use_fast:
                L._FAST_SPECS = link_fast
        assert link.counters.accepted == 3 and link.heard_target
        samples.append((h.att, h.pos, h.obs))
        veh.send(broken)  # through pymavlink's decoder: the ATTITUDE is a bad frame, the rest is handed on
        link.poll(1.0)
        assert link.counters.bad_frames == 1 and len(h.pos) == 2 and len(h.att) == 1 and len(h.obs) == 2
    assert samples[0] == samples[1]
    (att,), (pos,), ((sysid, obs),) = (x[:1] for x in samples[0])
    assert sysid == 42 and att.time_boot_ms == 40 and pos.time_boot_ms == 40
    assert math.isfinite(att.theta_rad) and pos.x_m != obs.x_m
