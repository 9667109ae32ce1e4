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
