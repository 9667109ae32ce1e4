"""SYS_STATUS of the bundled vehicle, decoded from the bytes it sends: the sensor, pre-arm and geofence bits."""

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.config import VehicleConfig, load_scenario_world
from sim_vehicle.resources import config_path
from sim_vehicle.server import VehicleServer


class _Sink:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


def _sys_status(tmp_path) -> mavlink2.MAVLink_sys_status_message:
    srv = VehicleServer(VehicleConfig(), load_scenario_world(config_path("scenarios/a.yaml")), [], tmp_path)
    sink = _Sink()
    srv.mav = mavlink2.MAVLink(sink, srcSystem=1, srcComponent=1)
    srv._send_sys_status()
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
