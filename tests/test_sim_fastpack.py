"""The lean telemetry framer produces exactly pymavlink's frames (and so the same CRCs and sequence)."""

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.fastpack import FastSender


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))


@pytest.mark.parametrize(
    "cls, fields",
    [
        (mavlink2.MAVLink_attitude_message, (1234, 0.0, -0.1745, 0.0, 0.0, 0.25, 0.0)),
        (mavlink2.MAVLink_attitude_message, (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),  # all zeros: 1-byte payload
        (mavlink2.MAVLink_local_position_ned_message, (4_000_000_000, 2.0, 0.0, -3.0, 0.5, 0.0, -1.0)),
        (mavlink2.MAVLink_attitude_quaternion_message,
         (8, math.cos(0.1), 0.0, math.sin(0.1), 0.0, 0.0, -0.2, 0.0, [0.0, 0.0, 0.0, 0.0])),
    ],
)
def test_fast_frames_equal_pymavlink_frames(cls, fields):
    a_sink, b_sink = _Sink(), _Sink()
    a = mavlink2.MAVLink(a_sink, srcSystem=101, srcComponent=196)
    b = mavlink2.MAVLink(b_sink, srcSystem=101, srcComponent=196)
    fast = FastSender(b, cls)
    for _ in range(300):  # across a sequence wrap
        a.send(cls(*fields))
        fast.send(*fields)
    assert a_sink.frames == b_sink.frames
    assert a.seq == b.seq
    parsed = mavlink2.MAVLink(None).parse_buffer(b"".join(b_sink.frames))
    assert len(parsed) == 300 and parsed[0].get_type() == cls.msgname


def test_trivial_clients_quick_parser_agrees_with_pymavlink():
    from sim_vehicle.testing import _parse_datagram

    sink = _Sink()
    v = mavlink2.MAVLink(sink, srcSystem=1, srcComponent=1)
    o = mavlink2.MAVLink(sink, srcSystem=101, srcComponent=196)
    o.local_position_ned_send(4, -2.5, 0.0, 0.0, 0.0, 0.0, 1.25)
    v.heartbeat_send(2, 12, 129, 6 << 16, 4)
    v.local_position_ned_send(4, 2.0, 0.0, -3.0, 0.5, 0.0, -1.0)
    v.attitude_quaternion_send(4, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    v.attitude_send(4, 0.0, -0.1745, 0.0, 0.0, 0.0, 0.0)  # trailing zeros truncated on the wire
    data = b"".join(sink.frames)
    ref = mavlink2.MAVLink(None).parse_buffer(data)
    got = _parse_datagram(data, mavlink2.MAVLink(None))
    assert [m.get_type() for m in got] == [m.get_type() for m in ref]
    for a, b in zip(got, ref):
        assert (a.get_srcSystem(), a.get_srcComponent()) == (b.get_srcSystem(), b.get_srcComponent())
        for f in b.get_fieldnames():
            assert getattr(a, f) == getattr(b, f)
    bad = bytearray(data)
    bad[-5] ^= 0xFF  # corrupt the ATTITUDE: no quick decode, pymavlink drops it as bad data
    got = _parse_datagram(bytes(bad), mavlink2.MAVLink(None))
    assert "ATTITUDE" not in [m.get_type() for m in got if m is not None]


_SAT_FIELDS = ("time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "target_system",
               "target_component", "type_mask")


def _setpoint_frames(n: int, seed: int) -> list[bytes]:
    """n SET_ATTITUDE_TARGET frames as the companion sends them (pymavlink's encoder), random fields, some of
    them zero (so that the payload's trailing zero bytes are dropped on the wire)."""
    import random

    rnd = random.Random(seed)
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=rnd.choice([1, 250]), srcComponent=rnd.choice([1, 191]))
    for i in range(n):
        zero = rnd.random() < 0.3
        rates = [0.0 if zero else rnd.uniform(-3.0, 3.0) for _ in range(3)]
        thrust = 0.0 if zero and rnd.random() < 0.5 else rnd.uniform(0.0, 1.0)
        mav.set_attitude_target_send(rnd.randrange(0, 2**32), 0 if zero else rnd.randrange(256),
                                     0 if zero else rnd.randrange(256), 0 if zero else rnd.choice([7, 128, 135]),
                                     [1.0, 0.0, 0.0, 0.0] if i % 2 else [rnd.uniform(-1, 1) for _ in range(4)],
                                     *rates, thrust)
    return sink.frames


def test_the_fast_setpoint_decoder_gives_pymavlink_s_values():
    from sim_vehicle.fastpack import fast_decode_setpoint

    frames = _setpoint_frames(400, 5)
    assert any(len(f) < 12 + 39 for f in frames) and any(len(f) == 12 + 39 for f in frames)
    for f in frames:
        ref = mavlink2.MAVLink(None).parse_buffer(f)
        assert len(ref) == 1
        ref = ref[0]
        got = fast_decode_setpoint(f)
        assert got is not None
        assert got.get_type() == ref.get_type() == "SET_ATTITUDE_TARGET"
        assert (got.get_srcSystem(), got.get_srcComponent()) == (ref.get_srcSystem(), ref.get_srcComponent())
        assert bytes(got.get_msgbuf()) == bytes(ref.get_msgbuf()) == f
        for name in _SAT_FIELDS:
            a, b = getattr(got, name), getattr(ref, name)
            assert type(a) is type(b) and a == b, name  # the same Python values, bit for bit (floats from <f)


def test_anything_but_one_clean_setpoint_frame_goes_to_pymavlink():
    from sim_vehicle.fastpack import fast_decode_setpoint

    f = _setpoint_frames(2, 6)
    bad_crc = bytearray(f[0])
    bad_crc[-1] ^= 0x01
    signed = bytearray(f[0])
    signed[2] = 0x01
    compat = bytearray(f[0])
    compat[3] = 0x01
    sink = _Sink()
    mavlink2.MAVLink(sink, srcSystem=1, srcComponent=1).heartbeat_send(2, 12, 129, 0, 4)
    for data in (bytes(bad_crc), bytes(signed), bytes(compat), f[0] + f[1], f[0] + b"\x00", f[0][:-1], b"\x55" + f[0],
                 sink.frames[0], b"", bytes(f[0][:11])):
        assert fast_decode_setpoint(data) is None


def test_the_vehicle_endpoint_hands_on_the_same_setpoints_either_way(monkeypatch):
    """Endpoint.recv_all on datagrams: the fast decode and pymavlink's parser (forced) give the same messages,
    and a broken datagram is still pymavlink's (a None for the bad frame)."""
    import sim_vehicle.endpoints as ep_mod
    from sim_vehicle.endpoints import Endpoint

    frames = _setpoint_frames(50, 7)
    broken = frames[3][:-2]

    class _Conn:
        def __init__(self, datagrams):
            self.d = list(datagrams)

        def recv(self, _n):
            return self.d.pop(0) if self.d else b""

    def read(force_pymavlink: bool):
        if force_pymavlink:
            monkeypatch.setattr(ep_mod, "fast_decode_setpoint", lambda data: None)
        else:
            monkeypatch.undo()
        ep = Endpoint("memory", "link")
        ep.conn, ep._datagrams = _Conn([*frames[:10], broken, *frames[10:]]), True
        return ep.recv_all()

    fast, slow = read(False), read(True)
    assert len(fast) == len(slow) == 51
    assert fast[10] is None and slow[10] is None  # the broken frame: counted as bad by the dispatcher
    assert sum(type(m).__name__ == "FastSetpoint" for m in fast) == 50
    for a, b in zip(fast, slow):
        if b is None:
            continue
        assert type(b).__name__ != "FastSetpoint"
        for name in _SAT_FIELDS:
            assert getattr(a, name) == getattr(b, name)
