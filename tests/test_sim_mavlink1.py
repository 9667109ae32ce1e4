"""The bundled vehicle refuses MAVLink 1 frames: a v1 COMMAND_LONG must not arm it (the same command as
MAVLink 2 does, the control case)."""

from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from sim_vehicle.config import VehicleConfig, load_scenario_world
from sim_vehicle.server import VehicleServer
from sim_vehicle.truth import TruthLog

ARM = 400


def _server(tmp_path):
    srv = VehicleServer(VehicleConfig(), load_scenario_world("config/scenarios/a.yaml"), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids)
    srv.endpoints = []
    return srv


def _decoded(frame: bytes):
    dec = mav2.MAVLink(None)  # the vehicle's parser (it decodes both versions)
    msgs = dec.parse_buffer(frame)
    assert msgs and msgs[0].get_type() == "COMMAND_LONG"
    return msgs[0]


def test_a_mavlink1_command_long_does_not_arm_the_vehicle_and_is_counted(tmp_path):
    srv = _server(tmp_path)
    v1 = mav1.MAVLink(None, srcSystem=1, srcComponent=191)
    srv._dispatch(_decoded(bytes(v1.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(v1))))
    assert not srv.autopilot.armed and srv.rejected_v1 == 1
    v2 = mav2.MAVLink(None, srcSystem=1, srcComponent=191)
    srv._dispatch(_decoded(bytes(v2.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(v2))))
    assert srv.autopilot.armed and srv.rejected_v1 == 1


class _StubServer:
    def __init__(self, started):
        import threading

        self.mission_start_tick = 0 if started else None
        self.stopped = threading.Event()
        self.reason = None

    def request_stop(self, reason):
        self.reason = reason
        self.stopped.set()


def test_duration_also_bounds_the_wait_for_a_mission_that_never_starts():
    from sim_vehicle.cli import _bound_pre_mission

    idle = _StubServer(started=False)
    _bound_pre_mission(idle, 0.05, grace_s=0.0)
    assert idle.stopped.wait(30.0) and "no mission" in idle.reason
    flying = _StubServer(started=True)
    t = _bound_pre_mission(flying, 0.05, grace_s=0.0)
    t.join(30.0)
    assert not flying.stopped.is_set()  # a mission in progress is bounded by --duration itself
