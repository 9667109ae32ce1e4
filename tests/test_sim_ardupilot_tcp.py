"""The ArduCopter personality over TCP (``--connect tcpin:``, as ArduPilot SITL serves 5760): the endpoint's
byte-stream parsing with frames split and merged across writes, reconnects, and a real vehicle process flown
in lockstep in 3D by a small pymavlink ``tcp:`` client (no companion)."""

import json
import math
import socket
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.physics3d import command_for_thrust
from sim_vehicle.endpoints import TCP_NEW_PEER, Endpoint
from sim_vehicle.testing import start_vehicle


def free_tcp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


ENC = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)


def _collect(ep, want, timeout_s=2.0):
    got = []
    t_end = time.monotonic() + timeout_s
    while len([m for m in got if m is not None]) < want and time.monotonic() < t_end:
        got += ep.recv_all()
        time.sleep(0.001)
    return got


def _send_pieces(ep, sock, pieces):
    msgs = []
    for p in pieces:
        sock.sendall(p)
        time.sleep(0.01)  # separate segments: each recv sees only a part
        msgs += ep.recv_all()
    return msgs


@pytest.mark.timeout(30)
def test_tcpin_endpoint_parses_frames_split_and_merged_across_writes_and_serves_a_second_client():
    port = free_tcp_port()
    ep = Endpoint(f"tcpin:127.0.0.1:{port}", "link")
    ep.open()
    frames = [ENC.set_attitude_target_encode(i, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.1 * i, 0.0, 0.3).pack(ENC)
              for i in range(6)]
    f0 = frames[0]
    # frame 0 in three pieces, frames 1 and 2 merged with the first part of 3, then the rest of 3 with 4
    pieces = [f0[:3], f0[3:20], f0[20:], frames[1] + frames[2] + frames[3][:10], frames[3][10:] + frames[4],
              frames[5]]
    try:
        for client in (1, 2):  # the second client after the first one closed
            c = socket.create_connection(("127.0.0.1", port))
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                msgs = _send_pieces(ep, c, pieces)
                msgs += _collect(ep, 6 - len([m for m in msgs if m is not None]), 1.0)
                good = [m for m in msgs if m is not None]
                assert None not in msgs  # nothing counted as a bad frame
                assert [m.time_boot_ms for m in good] == [0, 1, 2, 3, 4, 5]
                assert [round(m.body_pitch_rate, 6) for m in good] == [round(0.1 * i, 6) for i in range(6)]
                assert ep.conn.clients_served == client
                # the vehicle's writes reach the client whole
                ep.write(frames[0] + frames[1])
                data = b""
                c.settimeout(0.2)
                t_end = time.monotonic() + 2.0
                while len(data) < len(frames[0]) + len(frames[1]) and time.monotonic() < t_end:
                    try:
                        data += c.recv(4096)
                    except socket.timeout:
                        pass
                assert data == frames[0] + frames[1]
            finally:
                c.close()
            time.sleep(0.05)
            ep.recv_all()  # notices the close and frees the port for the next client
            assert ep.conn.port is None
    finally:
        ep.close()


@pytest.mark.timeout(30)
def test_a_new_client_starts_with_a_clean_parser():
    port = free_tcp_port()
    ep = Endpoint(f"tcpin:127.0.0.1:{port}", "link")
    ep.open()
    try:
        frame = ENC.heartbeat_encode(18, 8, 0, 0, 4, 3).pack(ENC)
        c = socket.create_connection(("127.0.0.1", port))
        c.sendall(frame[:7])  # half a frame, then the client goes away
        time.sleep(0.05)
        ep.recv_all()
        c.close()
        time.sleep(0.05)
        ep.recv_all()
        c2 = socket.create_connection(("127.0.0.1", port))
        c2.sendall(frame)
        msgs = _collect(ep, 1, 2.0)
        assert [m.get_type() for m in msgs if m is not None] == ["HEARTBEAT"]
        c2.close()
    finally:
        ep.close()
    assert TCP_NEW_PEER not in msgs


def _level_scenario(tmp_path):
    text = open("config/scenarios/c.yaml").read().replace(
        "initial_state: {x_m: 0.0, y_m: 2.0, theta_rad: -1.5707963267948966,",
        "initial_state: {x_m: 0.5, y_m: 2.0, theta_rad: 0.0,")
    p = tmp_path / "level.yaml"
    p.write_text(text)
    return p


def _connect(port, timeout_s=15.0):
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                              retries=1)
        except OSError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.1)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_ardupilot_vehicle_over_tcpin_flies_guided_in_lockstep_with_a_pymavlink_tcp_client(tmp_path):
    port = free_tcp_port()
    out = tmp_path / "veh"
    proc = start_vehicle(_level_scenario(tmp_path), f"tcpin:127.0.0.1:{port}", out, "--config",
                         "config/vehicle_ardupilot.yaml", "--autopilot", "ardupilot", "--dynamics", "3d",
                         "--lockstep", "--duration", "3")
    conn = None
    try:
        conn = _connect(port)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and (hb.autopilot, hb.type, hb.custom_mode) == (3, 2, 5)
        conn.mav.param_request_read_send(1, 1, b"GUID_OPTIONS", -1)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert pv.param_id == "GUID_OPTIONS" and int(pv.param_value) & 8 and pv.param_type == 6
        conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.command == 400 and ack.result == 0
        conn.mav.command_long_send(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0)  # GUIDED, no setpoint stream yet
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.command == 176 and ack.result == 0
        hover = command_for_thrust(9.81, 40.0, 0.3)
        lpn = None
        guided_seen = False
        answered = 0
        t_end = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < t_end:
            m = conn.recv_match(blocking=True, timeout=1.0)
            if m is None:
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == 1:
                guided_seen |= m.custom_mode == 4
            elif t == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1:
                lpn = m
            elif t == "ATTITUDE":
                # hold 2 m up, level, on the plane: a crude 3D hover, all three rates and thrust
                f = 9.81 + 3.0 * ((-2.0 - (lpn.z if lpn else -2.0)) * -1.0) - 3.0 * (-(lpn.vz if lpn else 0.0))
                u = command_for_thrust(max(f, 0.0), 40.0, 0.3) if lpn else hover
                sp = ENC.set_attitude_target_encode(m.time_boot_ms, 1, 1, 128, [1, 0, 0, 0], -8.0 * m.roll,
                                                    -8.0 * m.pitch, -8.0 * m.yaw, u).pack(ENC)
                # split every setpoint across two writes: the vehicle must reassemble the byte stream
                conn.port.sendall(sp[:9])
                conn.port.sendall(sp[9:])
                answered += 1
        assert guided_seen
        assert proc.wait(timeout=20) == 0
    finally:
        if conn is not None:
            conn.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    s = json.loads((out / "truth_summary.json").read_text())
    assert s["autopilot"] == "ardupilot" and s["dynamics"] == "3d"
    assert s["duration_s"] == pytest.approx(3.0, abs=0.01) and s["exit_reason"] == "duration"
    assert s["bad_frames"] == 0 and s["rejected_setpoints"] == 0
    assert s["lockstep_timeouts"] <= 2  # lockstep held over TCP
    assert s["accepted_setpoints"] >= 700 and answered >= 700
    assert s["max_abs_roll_rad"] < 0.05 and s["max_abs_lateral_m"] < 0.05 and not s["collided"]
