"""SYS_STATUS of the bundled vehicle, decoded from the bytes it sends: the sensor, pre-arm and geofence bits."""

import os
import shutil
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.config import VehicleConfig, load_scenario_world
from sim_vehicle.resources import config_path
from sim_vehicle.server import VehicleServer
from sim_vehicle.testing import free_udp_port, start_vehicle


class _Sink:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


def _sys_status(tmp_path) -> mavlink2.MAVLink_sys_status_message:
    srv = VehicleServer(VehicleConfig(), load_scenario_world(config_path("scenarios/a.yaml")), [], tmp_path)
    sink = _Sink()
    srv.streams.mav = mavlink2.MAVLink(sink, srcSystem=1, srcComponent=1)  # the telemetry streams own the encoder
    srv.streams._send_sys_status()
    parser = mavlink2.MAVLink(None)
    msgs = [m for m in parser.parse_buffer(bytes(sink.data)) or []]
    assert [m.get_type() for m in msgs] == ["SYS_STATUS"]
    return msgs[0]


def test_no_geofence_is_reported_as_absent_disabled_and_healthy(tmp_path):
    m = _sys_status(tmp_path)
    fence = mavlink2.MAV_SYS_STATUS_GEOFENCE
    assert m.onboard_control_sensors_present & fence == 0
    assert m.onboard_control_sensors_enabled & fence == 0
    # MAVProxy's fence module announces "fence breach" when this bit is clear, present or not
    assert m.onboard_control_sensors_health & fence == fence


def test_sensor_and_prearm_bits_are_present_enabled_and_healthy(tmp_path):
    m = _sys_status(tmp_path)
    needed = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
              | mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
    for field in ("onboard_control_sensors_present", "onboard_control_sensors_enabled",
                  "onboard_control_sensors_health"):
        assert getattr(m, field) & needed == needed, field
    # every sensor that is present and enabled is healthy
    assert m.onboard_control_sensors_present & ~m.onboard_control_sensors_health == 0


@pytest.mark.mavproxy
@pytest.mark.integration
@pytest.mark.timeout(120)
def test_mavproxy_fence_module_announces_no_breach(tmp_path):
    """MAVProxy with its fence module, connected to the vehicle: it hears SYS_STATUS (1 Hz) and stays quiet."""
    exe = shutil.which("mavproxy.py")
    if exe is None:
        pytest.skip("mavproxy.py is not installed")
    port = free_udp_port()
    vehicle = start_vehicle(str(config_path("scenarios/a.yaml")), f"udpout:127.0.0.1:{port}", tmp_path / "veh",
                            "--speedup", "1")
    log_path = tmp_path / "mavproxy.log"
    with open(log_path, "wb") as log:
        mp = subprocess.Popen(
            [sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--daemon", "--non-interactive",
             "--default-modules=fence", f"--state-basedir={tmp_path}", "--mav20"],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path,
            env=dict(os.environ, HOME=str(tmp_path)))
        try:
            t_end = time.monotonic() + 90.0
            while time.monotonic() < t_end and b"online system 1" not in log_path.read_bytes():
                assert mp.poll() is None, log_path.read_text()
                time.sleep(0.2)
            assert b"online system 1" in log_path.read_bytes(), log_path.read_text()
            time.sleep(4.0)  # several SYS_STATUS at 1 Hz after the vehicle came online
        finally:
            mp.terminate()
            try:
                mp.wait(timeout=10)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait()
            vehicle.terminate()
            vehicle.wait(timeout=10)
    text = log_path.read_text()
    assert "fence breach" not in text, text
