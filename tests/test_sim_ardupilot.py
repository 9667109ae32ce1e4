"""The bundled vehicle's ArduCopter personality, in-process: HEARTBEAT, modes, GUIDED rules, GUID_* params."""

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.config import AutopilotConfig, PlaneConfig, SensorConfig, VehicleConfig, load_scenario_world
from sim_vehicle.server import VehicleServer
from sim_vehicle.truth import COLUMNS_3D, TruthLog

QUIET = SensorConfig(position_noise_m=0.0, velocity_noise_m_s=0.0, angle_noise_rad=0.0,
                     angular_rate_noise_rad_s=0.0)


def level(tmp_path, theta=0.0, vy=0.0):
    text = open("config/scenarios/c.yaml").read().replace(
        "initial_state: {x_m: 0.0, y_m: 2.0, theta_rad: -1.5707963267948966, vx_m_s: 0.0, vy_m_s: 0.0,",
        f"initial_state: {{x_m: 1.0, y_m: 2.0, theta_rad: {theta}, vx_m_s: 0.0, vy_m_s: {vy},")
    assert f"vy_m_s: {vy}," in text
    p = tmp_path / "level.yaml"
    p.write_text(text)
    return p


def make(tmp_path, dynamics="3d", options=8, timeout_s=3.0, theta=0.0, vy=0.0, **kw):
    cfg = replace(VehicleConfig(), dynamics=dynamics, sensors=QUIET,
                  autopilot=replace(AutopilotConfig(), profile="ardupilot", ardupilot_guid_options=options,
                                    ardupilot_guid_timeout_s=timeout_s), **kw)
    srv = VehicleServer(cfg, load_scenario_world(level(tmp_path, theta, vy)), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids, COLUMNS_3D if srv.dynamics_3d else ())
    srv.endpoints = []
    return srv


ENC = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)


def deliver(srv, msg):
    """Pack with a ground-station encoder, parse as the vehicle would, dispatch; return what it sent."""
    m = mavlink2.MAVLink(None).parse_buffer(msg.pack(ENC))[0]
    srv._dispatch(m)
    srv.streams.drain_notices()
    if srv.autopilot.changed:
        srv.streams.send_heartbeat()
    out = mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts)) or []
    srv._batch.parts.clear()
    return out


def of(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


def set_mode_cmd(number):
    return ENC.command_long_encode(1, 1, 176, 0, 1, number, 0, math.nan, math.nan, math.nan, math.nan)


def test_heartbeat_is_arducopter_in_loiter(tmp_path):
    srv = make(tmp_path)
    srv.streams.send_heartbeat()
    hb = mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts))[0]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 3, 5)  # QUADROTOR, ARDUPILOTMEGA, LOITER
    assert hb.base_mode == 1  # CUSTOM_MODE_ENABLED, disarmed
    srv._batch.parts.clear()
    out = deliver(srv, ENC.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert of(out, "COMMAND_ACK")[0].result == 0
    hb = of(out, "HEARTBEAT")[-1]
    assert hb.base_mode == 1 | 128 and hb.system_status == 4


@pytest.mark.parametrize("path", ["command", "set_mode"])
def test_mode_changes_by_both_paths_and_unknown_numbers_are_refused(tmp_path, path):
    srv = make(tmp_path)

    def change(number):
        msg = set_mode_cmd(number) if path == "command" else ENC.set_mode_encode(1, 1, number)
        out = deliver(srv, msg)
        return of(out, "COMMAND_ACK")[0].result, out

    for number, internal in ((17, "HOLD"), (4, "OFFBOARD"), (20, "OFFBOARD"), (5, "HOLD"), (9, "LAND"), (0, "HOLD")):
        result, out = change(number)
        assert result == 0
        assert srv.autopilot.mode == internal and srv.autopilot.ap_mode_number == number
        assert of(out, "HEARTBEAT")[-1].custom_mode == number  # a HEARTBEAT at once on the change
    before = srv.autopilot.mode_changes
    result, out = change(6)  # PX4's OFFBOARD main mode is not an ArduCopter mode this vehicle offers
    assert result == 2 and srv.autopilot.ap_mode_number == 0 and srv.autopilot.mode_changes == before
    assert any("unknown mode" in m.text for m in of(out, "STATUSTEXT"))


def test_guided_needs_no_setpoint_stream_and_starts_the_mission(tmp_path):
    srv = make(tmp_path)
    assert srv.autopilot.last_setpoint_t_s is None
    out = deliver(srv, set_mode_cmd(4))
    assert of(out, "COMMAND_ACK")[0].result == 0 and srv.autopilot.mission_start_pending


def _fly(srv, periods, answer=None):
    """step periods in-process: mission start handling as in step_period, without sockets or waiting."""
    for _ in range(periods):
        ap = srv.autopilot
        t_s = srv.vehicle_time_s()
        if answer is not None:
            answer(srv, t_s)
        if ap.mission_started:
            ap.update(t_s, srv.plant.on_ground)
        if ap.mission_start_pending:
            ap.mission_start_pending = False
            ap.mission_started = True
            srv.mission_start_tick = srv.tick + srv.clock.substeps
            srv.tick += srv.clock.substeps
        elif ap.mission_started:
            srv._integrate_period()
        else:
            srv.tick += srv.clock.substeps


def _arm_guided(srv):
    deliver(srv, ENC.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    deliver(srv, set_mode_cmd(4))


@pytest.mark.parametrize("dynamics", ["3d", "planar"])
def test_guided_before_any_setpoint_levels_and_holds_altitude(tmp_path, dynamics):
    # start tilted (0.3 rad in the plane, and rolled 0.2 in 3D) and climbing at 1 m/s
    kw = {"dynamics_3d": replace(VehicleConfig().dynamics_3d, initial_roll_rad=0.2)} if dynamics == "3d" else {}
    srv = make(tmp_path, dynamics=dynamics, theta=0.3, vy=1.0, **kw)
    _arm_guided(srv)
    _fly(srv, 250 * 4)
    out = b"".join(srv._batch.parts)
    texts = [m.text for m in of(mavlink2.MAVLink(None).parse_buffer(out) or [], "STATUSTEXT")]
    srv.streams.drain_notices()
    texts += [m.text for m in of(mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts)) or [],
                                 "STATUSTEXT")]
    assert sum("levelling" in t for t in texts) == 1  # said once
    assert srv.autopilot.mode == "OFFBOARD" and srv.autopilot.failsafes == 0  # no mode change
    if dynamics == "3d":
        vy, roll, pitch = -srv.plant.vd, *srv.plant.euler()[:2]
    else:
        vy, roll, pitch = srv.plant.vy, 0.0, -srv.plant.theta
    assert abs(vy) < 0.02 and abs(roll) < 1e-3 and abs(pitch) < 1e-3


def test_guid_timeout_levels_after_setpoints_stop_and_resumes_on_the_next(tmp_path):
    srv = make(tmp_path, timeout_s=1.0)
    _arm_guided(srv)

    def tilt_right(s, t_s):  # a roll-rate setpoint until 1 s of vehicle time, then nothing
        if t_s < 1.0:
            assert s.autopilot.setpoint(t_s, 0.3, 0.0, 0.0, 0.31, 128)

    _fly(srv, 250 * 1, tilt_right)
    roll_at_stop = srv.plant.euler()[0]
    assert roll_at_stop > 0.2 and not srv.autopilot.levelling
    _fly(srv, int(250 * 0.9))  # within GUID_TIMEOUT: the last setpoint (rolling right) is still flown
    assert srv.plant.euler()[0] > roll_at_stop and not srv.autopilot.levelling
    _fly(srv, 250 * 3)  # after it: levelled, climb rate zero, still GUIDED
    assert srv.autopilot.levelling and srv.autopilot.mode == "OFFBOARD"
    assert abs(srv.plant.euler()[0]) < 1e-3 and abs(srv.plant.vd) < 0.02
    srv.autopilot.setpoint(srv.vehicle_time_s(), 0.0, 0.0, 0.0, 0.31, 128)
    _fly(srv, 1)
    assert not srv.autopilot.levelling


@pytest.mark.parametrize("dynamics", ["3d", "planar"])
def test_without_bit_3_thrust_is_a_climb_rate(tmp_path, dynamics):
    srv = make(tmp_path, dynamics=dynamics, options=0)
    _arm_guided(srv)
    demand = {"thrust": 0.5}

    def stream(s, t_s):
        assert s.autopilot.setpoint(t_s, 0.0, 0.0, 0.0, demand["thrust"], 128)

    def vy():
        return -srv.plant.vd if dynamics == "3d" else srv.plant.vy

    _fly(srv, 250 * 2, stream)
    assert abs(vy()) < 0.02  # 0.5 holds altitude (as thrust it would climb: 0.5 * 40 N > m g)
    demand["thrust"] = 1.0
    _fly(srv, 250 * 2, stream)
    assert vy() == pytest.approx(2.5, abs=0.05)  # full climb
    demand["thrust"] = 0.3
    _fly(srv, 250 * 2, stream)
    assert vy() == pytest.approx(-1.0, abs=0.05)  # (0.3 − 0.5) · 5 m/s


def test_with_bit_3_thrust_is_thrust(tmp_path):
    srv = make(tmp_path, options=8)
    _arm_guided(srv)
    _fly(srv, 250, lambda s, t: s.autopilot.setpoint(t, 0.0, 0.0, 0.0, 0.5, 128))
    # ArduPilot's mixer inverts MOT_THST_EXPO (the vehicle's k = 0.3): F = 40 · 0.5 = 20 N on 1 kg, not the raw
    # curve's 40 (0.7 · 0.5 + 0.3 · 0.25) = 17 N: climbs at ~10.2 m/s² from the first period on
    assert -srv.plant.vd == pytest.approx((20.0 - 9.81) * (1.0 - 0.004), rel=0.01)


def test_params_read_by_name_and_index_set_and_list(tmp_path):
    srv = make(tmp_path, options=8, timeout_s=3.0)
    out = deliver(srv, ENC.param_request_read_encode(1, 1, b"GUID_OPTIONS", -1))
    pv = of(out, "PARAM_VALUE")[0]
    assert (pv.param_id, pv.param_value, pv.param_type) == ("GUID_OPTIONS", 8.0, 6)  # INT32, the integer as float
    out = deliver(srv, ENC.param_request_read_encode(1, 1, b"GUID_TIMEOUT", -1))
    pv = of(out, "PARAM_VALUE")[0]
    assert (pv.param_id, pv.param_value, pv.param_type) == ("GUID_TIMEOUT", pytest.approx(3.0), 9)
    out = deliver(srv, ENC.param_request_read_encode(1, 1, b"", pv.param_index))
    assert of(out, "PARAM_VALUE")[0].param_id == "GUID_TIMEOUT"
    # set: answered with the new value, and it takes effect
    out = deliver(srv, ENC.param_set_encode(1, 1, b"GUID_OPTIONS", 0.0, 6))
    assert of(out, "PARAM_VALUE")[0].param_value == 0.0 and not srv.autopilot.thrust_is_thrust()
    out = deliver(srv, ENC.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.5, 9))
    assert of(out, "PARAM_VALUE")[0].param_value == 1.5 and srv.autopilot.guid_timeout_s == 1.5
    # refused values: the unchanged value comes back
    out = deliver(srv, ENC.param_set_encode(1, 1, b"GUID_OPTIONS", 8.5, 6))
    assert of(out, "PARAM_VALUE")[0].param_value == 0.0
    out = deliver(srv, ENC.param_set_encode(1, 1, b"GUID_TIMEOUT", float("nan"), 9))
    assert of(out, "PARAM_VALUE")[0].param_value == 1.5
    out = deliver(srv, ENC.param_set_encode(1, 1, b"MOT_THST_HOVER", 0.9, 9))  # read-only
    # MOT_THST_HOVER on ArduPilot's linear (linearised) scale: m g / F_max, not the motor command _command_for(m g)
    assert of(out, "PARAM_VALUE")[0].param_value == pytest.approx(9.81 / 40.0)
    out = deliver(srv, ENC.param_request_list_encode(1, 1))
    names = [p.param_id for p in of(out, "PARAM_VALUE")]
    assert "GUID_OPTIONS" in names and "GUID_TIMEOUT" in names and "MOT_THST_EXPO" in names
    assert "ATC_ANGLE_BOOST" in names
    assert len(names) == of(out, "PARAM_VALUE")[0].param_count
    assert "COM_OF_LOSS_T" not in names


def test_px4_profile_keeps_its_parameters_and_heartbeat(tmp_path):
    srv = VehicleServer(VehicleConfig(), load_scenario_world("config/scenarios/a.yaml"), [], tmp_path)
    assert [n for n, _ in srv.param_table] == ["COM_OF_LOSS_T", "MPC_THR_HOVER", "THR_MDL_FAC", "MAV_SYS_ID", "SIM_MASS_KG",
                                               "SIM_INERTIA", "SIM_F_MAX_N", "SIM_M_MAX_NM", "SIM_RATE_TAU_S"]
    srv.streams.send_heartbeat()
    hb = mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts))[0]
    assert (hb.autopilot, hb.custom_mode) == (12, (4 << 16) | (3 << 24))


def test_setpoints_get_no_ack_in_guided(tmp_path):
    srv = make(tmp_path)
    _arm_guided(srv)
    out = deliver(srv, ENC.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.3))
    assert not of(out, "COMMAND_ACK") and srv.autopilot.accepted_setpoints == 1


def test_planar_with_heading_rotates_the_telemetry(tmp_path):
    srv = make(tmp_path, dynamics="planar", plane=PlaneConfig(heading_rad=math.pi / 2, offset_m=5.0))
    meas = srv.streams.measure()
    for mid in (32, 31, 30):
        srv.streams.send_vehicle_stream(mid, 0, meas)
    msgs = {m.get_type(): m for m in mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts))}
    lpn, att = msgs["LOCAL_POSITION_NED"], msgs["ATTITUDE"]
    assert (lpn.x, lpn.y, lpn.z) == pytest.approx((0.0, 1.0, -2.0), abs=1e-6)  # planar ignores the offset
    assert att.yaw == pytest.approx(math.pi / 2)
