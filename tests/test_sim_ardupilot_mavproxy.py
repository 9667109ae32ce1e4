"""MAVProxy (PyPI) against the bundled vehicle's ArduCopter personality: it names the ArduCopter modes from
the HEARTBEAT and a GUIDED request sent through it switches the vehicle."""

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


@pytest.mark.timeout(120)
def test_mavproxy_reads_arducopter_modes_and_forwards_a_guided_switch(tmp_path):
    exe = shutil.which("mavproxy.py")
    if exe is None:
        pytest.skip("mavproxy.py is not installed")
    vehicle_port, out_port = free_udp_port(), free_udp_port()
    vehicle = start_vehicle("config/scenarios/c.yaml", f"udpout:127.0.0.1:{vehicle_port}", tmp_path / "veh",
                            "--autopilot", "ardupilot", "--dynamics", "3d", "--speedup", "1")
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", out_port))
    client.settimeout(0.5)
    log_path = tmp_path / "mavproxy.log"
    log = open(log_path, "wb")
    env = dict(os.environ, HOME=str(tmp_path))
    mp = subprocess.Popen(
        [sys.executable, exe, f"--master=udpin:127.0.0.1:{vehicle_port}", f"--out=udpout:127.0.0.1:{out_port}",
         "--daemon", "--non-interactive", "--default-modules=", f"--state-basedir={tmp_path}", "--mav20"],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path, env=env,
    )
    parser = mavlink2.MAVLink(None)
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    modes: list[int] = []
    ack = None
    sent = 0.0
    try:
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
    text = log_path.read_text(errors="replace")
    assert ack is not None and ack.result == 0, text[-2000:]
    assert modes[:2] == [5, 4]  # LOITER, then GUIDED
    assert "Mode LOITER" in text and "Mode GUIDED" in text, text[-2000:]  # MAVProxy's ArduCopter mode names
