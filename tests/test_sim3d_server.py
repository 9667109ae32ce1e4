"""The 3D vehicle inside the server (no sockets): telemetry golden values, truth, hold, gust, config."""

import csv
import json
import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.quaternion import Quaternion

from sim_vehicle.config import (
    Dynamics3DConfig,
    GustStepConfig,
    PlaneConfig,
    SensorConfig,
    VehicleConfig,
    load_scenario_world,
    load_vehicle_config,
)
from sim_vehicle.errors import VehicleConfigError
from sim_vehicle.protocol import MSG_ATTITUDE, MSG_ATTITUDE_QUATERNION, MSG_LOCAL_POSITION_NED
from sim_vehicle.server import VehicleServer
from sim_vehicle.truth import COLUMNS_3D, TruthLog

QUIET = SensorConfig(position_noise_m=0.0, velocity_noise_m_s=0.0, angle_noise_rad=0.0,
                     angular_rate_noise_rad_s=0.0)


def cfg3d(**d3) -> VehicleConfig:
    plane = d3.pop("plane", PlaneConfig())
    sensors = d3.pop("sensors", QUIET)
    return replace(VehicleConfig(), dynamics="3d", plane=plane, sensors=sensors,
                   dynamics_3d=replace(Dynamics3DConfig(), **d3))


def level(tmp_path, x=1.5, y=2.0, theta=0.0):
    """Scenario (c) starting level at (x, y): the shipped scenarios start on their side (pitch ±90°), where
    ZYX roll and yaw are degenerate."""
    text = open("config/scenarios/c.yaml").read().replace(
        "initial_state: {x_m: 0.0, y_m: 2.0, theta_rad: -1.5707963267948966,",
        f"initial_state: {{x_m: {x}, y_m: {y}, theta_rad: {theta},")
    assert f"x_m: {x}" in text
    path = tmp_path / "level.yaml"
    path.write_text(text)
    return path


def server(tmp_path, cfg, scenario=None):
    if scenario is None:
        scenario = level(tmp_path)
    srv = VehicleServer(cfg, load_scenario_world(scenario), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids, COLUMNS_3D if srv.dynamics_3d else ())
    srv.endpoints = []
    return srv


def frames_sent(srv):
    parser = mavlink2.MAVLink(None)
    data = b"".join(srv._batch.parts)
    srv._batch.parts.clear()
    return parser.parse_buffer(data) or []


def telemetry(srv):
    srv._emit_period_into_batch = None
    out = {}
    meas = srv.streams.measure()
    for mid in (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE_QUATERNION, MSG_ATTITUDE):
        srv.streams.send_vehicle_stream(mid, srv.time_boot_ms(), meas)
    for m in frames_sent(srv):
        out[m.get_type()] = m
    return out


def start_mission(srv, thrust=0.3):
    ap = srv.autopilot
    ap.armed = True
    assert ap.setpoint(srv.vehicle_time_s(), 0.0, 0.0, 0.0, thrust, 128)
    if srv.ardupilot:
        assert ap.command_mode_ardupilot(4, srv.vehicle_time_s()) == 0
    else:
        assert ap.command_mode("OFFBOARD", srv.vehicle_time_s()) == 0
    ap.mission_start_pending = False
    ap.mission_started = True
    srv.mission_start_tick = srv.tick


def test_roll_right_wing_down_reads_as_positive_attitude_roll(tmp_path):
    srv = server(tmp_path, cfg3d(initial_roll_rad=0.1))
    t = telemetry(srv)
    assert t["ATTITUDE"].roll == pytest.approx(0.1, abs=1e-7)
    assert t["ATTITUDE"].pitch == pytest.approx(0.0, abs=1e-7) and t["ATTITUDE"].yaw == pytest.approx(0.0, abs=1e-7)
    q = t["ATTITUDE_QUATERNION"]
    e = Quaternion([q.q1, q.q2, q.q3, q.q4]).euler  # pymavlink's own ZYX conversion
    assert list(e) == pytest.approx([0.1, 0.0, 0.0], abs=1e-6)


def test_heading_90_puts_the_plane_east_and_yaw_at_90(tmp_path):
    srv = server(tmp_path, cfg3d(plane=PlaneConfig(heading_rad=math.pi / 2)), scenario=level(tmp_path, theta=0.3))
    x0, y0 = srv.scenario.initial_state[:2]
    t = telemetry(srv)
    lpn = t["LOCAL_POSITION_NED"]
    assert lpn.x == pytest.approx(0.0, abs=1e-6) and lpn.y == pytest.approx(x0, abs=1e-6)
    assert lpn.z == pytest.approx(-y0, abs=1e-6)
    assert t["ATTITUDE"].yaw == pytest.approx(math.pi / 2, abs=1e-6)
    assert t["ATTITUDE"].pitch == pytest.approx(-0.3, abs=1e-6)
    q = t["ATTITUDE_QUATERNION"]
    e = Quaternion([q.q1, q.q2, q.q3, q.q4]).euler
    assert list(e) == pytest.approx([t["ATTITUDE"].roll, t["ATTITUDE"].pitch, t["ATTITUDE"].yaw], abs=1e-6)


def test_half_a_metre_right_of_the_plane_is_east_half_a_metre(tmp_path):
    srv = server(tmp_path, cfg3d(initial_lateral_m=0.5))
    assert telemetry(srv)["LOCAL_POSITION_NED"].y == pytest.approx(0.5, abs=1e-7)
    # offset and lateral add along e; at heading 90° e points south (x decreases)
    srv = server(tmp_path, cfg3d(initial_lateral_m=0.5, plane=PlaneConfig(heading_rad=math.pi / 2, offset_m=1.0)))
    assert telemetry(srv)["LOCAL_POSITION_NED"].x == pytest.approx(-1.5, abs=1e-6)


def test_yaw_error_and_pitch_in_attitude(tmp_path):
    # scenario b starts tilted: θ0 → pitch −θ0; a yaw error adds to the heading
    srv = server(tmp_path, cfg3d(initial_yaw_error_rad=0.2, plane=PlaneConfig(heading_rad=0.5)),
                 scenario=level(tmp_path, theta=-0.4))
    th0 = srv.scenario.initial_state[2]
    a = telemetry(srv)["ATTITUDE"]
    assert a.pitch == pytest.approx(-th0, abs=1e-6) and a.yaw == pytest.approx(0.7, abs=1e-6)


def test_the_shipped_scenarios_start_at_gimbal_lock_and_attitude_stays_consistent(tmp_path):
    # scenario (a) starts on its side: θ = −π/2 is pitch +90°; ZYX roll is reported 0 there, yaw the heading
    srv = server(tmp_path, cfg3d(plane=PlaneConfig(heading_rad=0.3)), scenario="config/scenarios/a.yaml")
    t = telemetry(srv)
    a, q = t["ATTITUDE"], t["ATTITUDE_QUATERNION"]
    assert (a.roll, a.pitch, a.yaw) == pytest.approx((0.0, math.pi / 2, 0.3), abs=1e-6)
    assert (q.q1, q.q2, q.q3, q.q4) == pytest.approx(
        (math.cos(0.15) * math.cos(math.pi / 4), -math.sin(0.15) * math.sin(math.pi / 4),
         math.cos(0.15) * math.sin(math.pi / 4), math.sin(0.15) * math.cos(math.pi / 4)), abs=1e-6)
    # and the truth's θ (the thrust axis's tilt in the plane) is −π/2, continuous through the lock
    st, _, _ = srv.plant.plane_state(srv.frame)
    assert st[2] == pytest.approx(-math.pi / 2, abs=1e-12)


def test_noise_is_per_axis_and_seeded(tmp_path):
    cfg = cfg3d(sensors=SensorConfig())
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = server(tmp_path / "a", cfg)
    b = server(tmp_path / "b", cfg)
    ma = [a.streams.measure() for _ in range(3000)]
    mb = [b.streams.measure() for _ in range(3000)]
    assert ma == mb  # same seed, same draws
    import numpy as np
    m = np.array(ma)
    truth = np.array(a.streams.measure()) * 0  # just the shape
    sd = m.std(axis=0)
    assert sd[0:3] == pytest.approx([0.01] * 3, rel=0.1)  # position on all 3 axes
    assert sd[3:6] == pytest.approx([0.02] * 3, rel=0.1)
    assert sd[6:9] == pytest.approx([0.005] * 3, rel=0.1)
    assert sd[9:12] == pytest.approx([0.02] * 3, rel=0.1)
    assert truth.shape == (12,)


def test_truth_columns_and_summary_in_3d(tmp_path):
    srv = server(tmp_path, cfg3d(initial_roll_rad=0.05, initial_lateral_m=0.2, initial_yaw_error_rad=-0.1))
    start_mission(srv)
    for _ in range(25):
        srv._integrate_period()
    srv.close()
    rows = list(csv.DictReader(open(tmp_path / "truth.csv")))
    cols = list(rows[0].keys())
    assert cols[-8:] == ["north_m", "east_m", "down_m", "lateral_m", "roll_rad", "pitch_rad", "yaw_rad",
                         "heading_error_rad"]
    r0 = rows[0]
    assert float(r0["lateral_m"]) == pytest.approx(0.2) and float(r0["east_m"]) == pytest.approx(0.2)
    assert float(r0["roll_rad"]) == pytest.approx(0.05) and float(r0["heading_error_rad"]) == pytest.approx(-0.1)
    assert float(r0["y_m"]) == pytest.approx(-float(r0["down_m"]))
    s = json.loads((tmp_path / "truth_summary.json").read_text())
    assert s["dynamics"] == "3d" and s["autopilot"] == "px4"
    assert s["max_abs_lateral_m"] >= 0.2 and s["max_abs_roll_rad"] >= 0.05
    assert s["max_abs_heading_error_rad"] == pytest.approx(0.1, abs=0.01)


def test_planar_summary_names_its_dynamics_and_has_no_3d_keys(tmp_path):
    srv = server(tmp_path, VehicleConfig())
    start_mission(srv)
    srv._integrate_period()
    s = srv.close()
    assert s["dynamics"] == "planar" and s["autopilot"] == "px4" and "max_abs_lateral_m" not in s


def test_lateral_step_gust_pushes_along_e_only_in_its_window(tmp_path):
    # motors off: only gravity and the gust act; 3 N along e at heading 90° (e = south) from 0.02 s for 0.1 s
    srv = server(tmp_path, cfg3d(plane=PlaneConfig(heading_rad=math.pi / 2),
                                 gust=GustStepConfig(force_n=3.0, start_s=0.02, duration_s=0.1)))
    start_mission(srv)
    srv.autopilot.armed = False
    for _ in range(50):  # 0.2 s
        srv._integrate_period()
    assert srv.plant.vn == pytest.approx(-3.0 * 0.1, abs=1e-9)  # Δv = F Δt / m along −north
    assert srv.plant.ve == pytest.approx(0.0, abs=1e-9)


def test_constant_lateral_wind_and_hold_brings_the_vehicle_back_to_the_plane(tmp_path):
    # HOLD in 3D: level roll, yaw to the heading, lateral back to 0, altitude held
    cfg = cfg3d(initial_roll_rad=0.2, initial_yaw_error_rad=0.3, initial_lateral_m=1.0,
                plane=PlaneConfig(heading_rad=0.4, offset_m=2.0))
    srv = server(tmp_path, cfg)
    start_mission(srv)
    srv.autopilot._set_mode("HOLD", 0.0, "test")
    y0 = srv.scenario.initial_state[1]
    for _ in range(250 * 8):
        srv._integrate_period()
    st, lat, (roll, pitch, yaw) = srv.plant.plane_state(srv.frame)
    assert abs(lat) < 0.02 and abs(roll) < 0.01 and abs(yaw - 0.4) < 0.01
    assert st[1] == pytest.approx(y0, abs=0.05)


def test_land_in_3d_descends_at_land_speed_and_touches_down(tmp_path):
    srv = server(tmp_path, cfg3d(initial_lateral_m=0.3), scenario=level(tmp_path, y=-7.0))
    start_mission(srv)
    srv.autopilot._set_mode("LAND", 0.0, "test")
    speeds = []
    for _ in range(250 * 30):
        srv._integrate_period()
        speeds.append(-srv.plant.vd)
        if srv.plant.on_ground:
            break
    assert srv.plant.on_ground and srv.plant.ground_impacts == 0
    assert speeds[-100] == pytest.approx(-1.0, abs=0.05)  # at land speed before touching down
    assert abs(srv.frame.from_ned(srv.plant.n, srv.plant.e, srv.plant.d)[2]) < 0.05  # back on the plane


def test_3d_offboard_thrust_map_applies_the_curve(tmp_path):
    srv = server(tmp_path, cfg3d(thrust_curve_factor=0.3))
    start_mission(srv, thrust=0.5)
    srv._integrate_period()
    srv.truth.close()
    rows = list(csv.DictReader(open(tmp_path / "truth.csv")))
    assert float(rows[0]["thrust_n"]) == pytest.approx(40.0 * (0.7 * 0.5 + 0.3 * 0.25))


def test_3d_hover_parameter_is_the_curve_hover(tmp_path):
    srv = server(tmp_path, cfg3d(thrust_curve_factor=0.3))
    hover = dict(srv.param_table)["MPC_THR_HOVER"]
    assert 0.3 * hover ** 2 + 0.7 * hover == pytest.approx(9.81 / 40.0)
    assert dict(server(tmp_path, VehicleConfig()).param_table)["MPC_THR_HOVER"] == pytest.approx(9.81 / 40.0)


def test_config_keys_are_read_and_checked(tmp_path):
    p = tmp_path / "v.yaml"
    p.write_text("vehicle: {dynamics: 3d}\nplane: {heading_rad: 0.5, offset_m: 1.0}\n"
                 "dynamics_3d: {thrust_curve_factor: 0.2, gust: {force_n: 2.0, start_s: 1.0, duration_s: 0.5},"
                 " initial_roll_rad: 0.1}\nautopilot: {profile: ardupilot, ardupilot_guid_options: 0,"
                 " ardupilot_guid_timeout_s: 1.5}\n")
    c = load_vehicle_config(p)
    assert c.dynamics == "3d" and c.plane == PlaneConfig(0.5, 1.0)
    assert c.dynamics_3d.thrust_curve_factor == 0.2 and c.dynamics_3d.gust == GustStepConfig(2.0, 1.0, 0.5)
    assert c.autopilot.profile == "ardupilot" and c.autopilot.ardupilot_guid_options == 0
    assert c.autopilot.ardupilot_guid_timeout_s == 1.5
    for text, key in (("vehicle: {dynamics: 2d}", "vehicle.dynamics"),
                      ("plane: {heading_rad: 4.0}", "plane.heading_rad"),
                      ("dynamics_3d: {thrust_curve_factor: 1.5}", "dynamics_3d.thrust_curve_factor"),
                      ("dynamics_3d: {gust: {wind: 1}}", "dynamics_3d.gust.wind"),
                      ("autopilot: {profile: apm}", "autopilot.profile"),
                      ("autopilot: {ardupilot_guid_options: 8.5}", "autopilot.ardupilot_guid_options"),
                      ("autopilot: {ardupilot_guid_timeout_s: 0}", "autopilot.ardupilot_guid_timeout_s")):
        p.write_text(text + "\n")
        with pytest.raises(VehicleConfigError) as ei:
            load_vehicle_config(p)
        assert key in str(ei.value) and str(p) in str(ei.value)


def test_shipped_3d_and_ardupilot_configs_load():
    c = load_vehicle_config("config/vehicle_3d.yaml")
    assert c.dynamics == "3d" and c.autopilot.profile == "px4"
    c = load_vehicle_config("config/vehicle_ardupilot.yaml")
    assert c.dynamics == "3d" and c.autopilot.profile == "ardupilot" and c.autopilot.ardupilot_guid_options & 8


def test_a_3d_server_flight_reproduces_the_planar_server_flight(tmp_path):
    # the whole server path (setpoint handling, thrust map with k = 0, wind, truth projection) in both modes
    import numpy as np

    from sim_vehicle.config import WindConfig

    wind = WindConfig(force_n=(0.4, -0.2))
    (tmp_path / "p").mkdir()
    (tmp_path / "t").mkdir()
    planar = server(tmp_path / "p", replace(VehicleConfig(), sensors=QUIET, wind=wind),
                    scenario=level(tmp_path, theta=0.2))
    three = server(tmp_path / "t", replace(cfg3d(thrust_curve_factor=0.0), wind=wind),
                   scenario=level(tmp_path, theta=0.2))
    rng = np.random.default_rng(7)
    for srv in (planar, three):
        start_mission(srv)
    worst = 0.0
    for _ in range(500):  # 2 s
        thrust, q = float(rng.uniform(0.1, 0.5)), float(rng.uniform(-2.0, 2.0))
        for srv in (planar, three):
            assert srv.autopilot.setpoint(srv.vehicle_time_s(), 0.0, q, 0.0, thrust, 128)
            srv._integrate_period()
        s3, lat, _ = three.plant.plane_state(three.frame)
        worst = max(worst, max(abs(a - b) for a, b in zip(planar.plant.state, s3)), abs(lat))
    assert worst < 1e-9, worst
    assert abs(planar.plant.x - 1.5) > 0.1  # it moved


def test_moving_obstacles_are_mapped_through_the_plane(tmp_path):
    # scenario c's disk starts at (−2.5, 0) in the plane; heading 90° and offset 1 m: NED (1·e, −2.5·u)
    srv = server(tmp_path, cfg3d(plane=PlaneConfig(heading_rad=math.pi / 2, offset_m=1.0)))

    class Capture:
        data = b""

        def write(self, d):
            Capture.data += d

    srv.endpoints = [Capture()]
    srv._emit_period()
    sent = mavlink2.MAVLink(None).parse_buffer(Capture.data) or []
    obs = [m for m in sent if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 101]
    assert len(obs) == 1
    o = obs[0]
    assert (o.x, o.y, o.z) == pytest.approx((-1.0, -2.5, 0.0), abs=1e-6)  # e = (−1, 0) at heading 90°
    # the vehicle's own clearance is measured in the plane, from its projection
    st, _, _ = srv.plant.plane_state(srv.frame)
    _, d = srv.world.clearances(st[0], st[1], 0.0)
    assert d[0] == pytest.approx(math.hypot(st[0] + 2.5, st[1]) - 0.5)


def test_cli_flags_override_the_file(tmp_path):
    from sim_vehicle import cli
    from sim_vehicle.config import with_overrides

    p = tmp_path / "v.yaml"
    p.write_text("vehicle: {dynamics: 3d}\nautopilot: {profile: ardupilot}\n")
    args = cli.build_parser().parse_args(["--scenario", "s", "--connect", "c", "--out", "o", "--dynamics", "planar",
                                          "--autopilot", "px4"])
    c = with_overrides(load_vehicle_config(p), dynamics=args.dynamics, profile=args.autopilot)
    assert c.dynamics == "planar" and c.autopilot.profile == "px4"
    c = with_overrides(load_vehicle_config(p), dynamics=None, profile=None)  # flags absent: the file's
    assert c.dynamics == "3d" and c.autopilot.profile == "ardupilot"
    assert cli.main(["--scenario", "s", "--connect", "c", "--out", str(tmp_path), "--dynamics", "2d"]) == 2
    assert cli.main(["--scenario", "s", "--connect", "c", "--out", str(tmp_path), "--autopilot", "apm"]) == 2
