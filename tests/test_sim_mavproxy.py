"""MAVProxy (PyPI) as a ground-station router between the bundled vehicle (its PX4 and ArduCopter personalities)
and a client: it connects to the vehicle and forwards telemetry out and commands in (run non-interactively)."""

import contextlib
import math
import os
import shutil
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.testing import free_udp_port, start_vehicle

pytestmark = [pytest.mark.mavproxy, pytest.mark.integration]


def _mavproxy_cmd():
    exe = shutil.which("mavproxy.py")
    if exe is None:
        pytest.skip("mavproxy.py is not installed")
    return [sys.executable, exe]


@contextlib.contextmanager
def _router(tmp_path, *vehicle_args):
    """The bundled vehicle -> MAVProxy (--master udpin) -> a UDP client socket (MAVProxy's --out); yields
    (client socket, MAVProxy's log path) and stops both processes afterwards."""
    cmd = _mavproxy_cmd()
    vehicle_port, out_port = free_udp_port(), free_udp_port()
    vehicle = start_vehicle("config/scenarios/c.yaml", f"udpout:127.0.0.1:{vehicle_port}", tmp_path / "veh",
                            "--speedup", "1", *vehicle_args)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", out_port))
    client.settimeout(0.5)
    log_path = tmp_path / "mavproxy.log"
    log = open(log_path, "wb")
    env = dict(os.environ, HOME=str(tmp_path))
    mp = subprocess.Popen(
        cmd + [f"--master=udpin:127.0.0.1:{vehicle_port}", f"--out=udpout:127.0.0.1:{out_port}", "--daemon",
               "--non-interactive", "--default-modules=", f"--state-basedir={tmp_path}", "--mav20"],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path, env=env,
    )
    try:
        yield client, log_path
    finally:
        client.close()
        mp.terminate()
        try:
            mp.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait()
        log.close()
        vehicle.terminate()
        vehicle.wait(timeout=10)


@pytest.mark.timeout(120)
def test_mavproxy_connects_and_forwards_both_ways(tmp_path):
    parser = mavlink2.MAVLink(None)
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    seen: dict[tuple[str, int], int] = {}
    ack = None
    sent = 0
    with _router(tmp_path) as (client, log_path):
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:
            try:
                data, peer = client.recvfrom(65535)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                key = (m.get_type(), m.get_srcSystem())
                seen[key] = seen.get(key, 0) + 1
                if m.get_type() == "COMMAND_ACK" and m.command == 512 and m.target_system == 255:
                    ack = m
            # once the vehicle's heartbeat came through, send a command through MAVProxy (at most 1 per s)
            if ("HEARTBEAT", 1) in seen and ack is None and sent < time.monotonic() - 1.0:
                sent = time.monotonic()
                client.sendto(enc.command_long_encode(1, 1, 512, 0, 148, *([math.nan] * 6)).pack(enc), peer)
            if (ack is not None and seen.get(("LOCAL_POSITION_NED", 1), 0) > 50
                    and seen.get(("ATTITUDE", 1), 0) > 50 and ("AUTOPILOT_VERSION", 1) in seen):
                break  # everything asserted below is in (ATTITUDE comes after LOCAL_POSITION_NED each period)
    assert ("HEARTBEAT", 1) in seen, log_path.read_text()[-2000:]
    assert seen.get(("LOCAL_POSITION_NED", 1), 0) > 50 and seen.get(("ATTITUDE", 1), 0) > 50
    assert ("LOCAL_POSITION_NED", 101) in seen  # the moving obstacle's own system is forwarded too
    assert ack is not None and ack.result == 0  # our command went in through MAVProxy, its ACK came out
    assert ("AUTOPILOT_VERSION", 1) in seen


@pytest.mark.timeout(120)
def test_mavproxy_reads_arducopter_modes_and_forwards_a_guided_switch(tmp_path):
    """Against the ArduCopter personality: MAVProxy names the ArduCopter modes from the HEARTBEAT, and a GUIDED
    request sent through it switches the vehicle."""
    parser = mavlink2.MAVLink(None)
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    modes: list[int] = []
    ack = None
    sent = 0.0
    with _router(tmp_path, "--autopilot", "ardupilot", "--dynamics", "3d") as (client, log_path):
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end:
            try:
                data, peer = client.recvfrom(65535)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                    assert m.autopilot == 3
                    if not modes or modes[-1] != m.custom_mode:
                        modes.append(m.custom_mode)
                if m.get_type() == "COMMAND_ACK" and m.command == 176 and m.target_system == 255:
                    ack = m
            if modes and ack is None and sent < time.monotonic() - 1.0:
                sent = time.monotonic()  # GUIDED through MAVProxy (at most once a second until acknowledged)
                client.sendto(enc.command_long_encode(1, 1, 176, 0, 1, 4, 0, *([math.nan] * 4)).pack(enc), peer)
            if 4 in modes and time.monotonic() > sent + 3.5 and b"Mode GUIDED" in log_path.read_bytes():
                break
    text = log_path.read_text(errors="replace")
    assert ack is not None and ack.result == 0, text[-2000:]
    assert modes[:2] == [5, 4]  # LOITER, then GUIDED
    assert "Mode LOITER" in text and "Mode GUIDED" in text, text[-2000:]  # MAVProxy's ArduCopter mode names
