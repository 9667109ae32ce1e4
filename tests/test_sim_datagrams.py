"""The vehicle parses each UDP datagram on its own: a broken datagram cannot swallow the next good one."""

import socket
import time

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.endpoints import Endpoint
from sim_vehicle.testing import free_udp_port


def _setpoint(enc, t_ms):
    return enc.set_attitude_target_encode(t_ms, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.1, 0.0, 0.5).pack(enc)


def test_truncated_datagram_does_not_swallow_the_next_setpoint():
    port = free_udp_port()
    ep = Endpoint(f"udpin:127.0.0.1:{port}", "test")
    ep.open()
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = _setpoint(enc, 1000)
        tx.sendto(good[: len(good) // 2], ("127.0.0.1", port))  # a frame cut in half
        tx.sendto(_setpoint(enc, 1004), ("127.0.0.1", port))
        msgs = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not any(
            m is not None and m.get_type() == "SET_ATTITUDE_TARGET" for m in msgs
        ):
            msgs += ep.recv_all()
            time.sleep(0.01)
        setpoints = [m for m in msgs if m is not None and m.get_type() == "SET_ATTITUDE_TARGET"]
        assert [m.time_boot_ms for m in setpoints] == [1004]
        assert None in msgs  # the broken datagram is reported (counted as a bad frame by the server)
    finally:
        tx.close()
        ep.close()


def _recv_until(ep, pred, seconds=2.0):
    msgs = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not pred(msgs):
        msgs += ep.recv_all()
        time.sleep(0.005)
    return msgs


def _heard(sock):
    try:
        return sock.recv(65535)
    except (BlockingIOError, socket.timeout):
        return None


def test_udpin_answers_every_peer_heard_or_with_authentication_only_the_remembered_ones():
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    for authenticate in (False, True):
        port = free_udp_port()
        ep = Endpoint(f"udpin:127.0.0.1:{port}", "test")
        ep.authenticate_peers = authenticate
        ep.open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.settimeout(0.3)
        try:
            ep.write(b"before")  # no peer yet: nothing sent, nothing raised
            tx.sendto(_setpoint(enc, 1000), ("127.0.0.1", port))
            msgs = _recv_until(ep, lambda ms: any(m is not None for m in ms))
            assert [m.time_boot_ms for m in msgs if m is not None] == [1000]
            peer = getattr(msgs[0], "_peer", None)
            ep.write(b"answer")
            if not authenticate:
                assert peer is None  # no authentication asked: the peer is known from its first datagram
                assert _heard(tx) == b"answer"
            else:
                assert peer is not None and peer[0] is ep  # the server decides (CommandHandler: a good signature)
                assert _heard(tx) is None  # not answered before it is remembered
                ep.remember_peer(peer[1])
                ep.write(b"answer")
                assert _heard(tx) == b"answer"
        finally:
            tx.close()
            ep.close()
