"""The server's per-period integration in-process (no sockets): gust statistics, actuator delay, mission start."""

import csv
import math
from dataclasses import replace

import numpy as np
import pytest

from sim_vehicle.config import VehicleConfig, WindConfig, load_scenario_world
from sim_vehicle.server import VehicleServer
from sim_vehicle.truth import TruthLog


def _server(tmp_path, cfg=None, scenario="config/scenarios/a.yaml"):
    srv = VehicleServer(cfg or VehicleConfig(), load_scenario_world(scenario), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids)
    srv.endpoints = []
    return srv


def _start_mission(srv):
    ap = srv.autopilot
    ap.armed = True
    assert ap.setpoint(0.0, 0.0, 0.0, 0.0, 0.25, 128)
    assert ap.command_mode("OFFBOARD", 0.0) == 0
    ap.mission_start_pending = False
    ap.mission_started = True
    srv.mission_start_tick = srv.tick


def test_gusts_are_an_ou_process_with_the_configured_std_and_correlation_time(tmp_path):
    cfg = replace(VehicleConfig(), wind=WindConfig(force_n=(0.0, 0.0), gust_std_n=2.0, gust_tau_s=0.5))
    srv = _server(tmp_path, cfg)
    srv.integrator.gust = [0.0, 0.0]
    xs = []
    for _ in range(200_000):
        srv.integrator.update_gust()
        xs.append(srv.integrator.gust[0])
    x = np.array(xs[1000:])
    assert x.std() == pytest.approx(2.0, rel=0.05)
    lag = int(round(0.5 / srv.clock.period_s))  # one correlation time
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)


def test_constant_wind_pushes_the_vehicle_downwind(tmp_path):
    cfg = replace(VehicleConfig(), wind=WindConfig(force_n=(1.5, 0.0)))
    srv = _server(tmp_path, cfg, scenario="config/scenarios/c.yaml")
    _start_mission(srv)
    srv.autopilot.armed = False  # motors off: only gravity and wind act
    for _ in range(250):
        srv._integrate_period()
    assert srv.plant.vx == pytest.approx(1.5 * 1.0, abs=1e-9)  # a = F/m over 1 s


def test_actuator_delay_applies_setpoints_late_on_the_physics_grid(tmp_path):
    cfg = replace(VehicleConfig(), actuator_delay_s=0.006)
    srv = _server(tmp_path, cfg)
    _start_mission(srv)
    srv._integrate_period()
    srv._integrate_period()  # the first setpoint (thrust 0.25 at t = 0) is in effect from 6 ms on
    t_s = srv.vehicle_time_s()
    assert srv.autopilot.setpoint(t_s, 0.0, 0.0, 0.0, 0.5, 128)
    srv._integrate_period()
    srv._integrate_period()
    srv.truth.close()
    rows = list(csv.DictReader(open(tmp_path / "truth.csv")))
    thrust = [float(r["thrust_n"]) for r in rows]
    assert thrust[:6] == [0.0] * 6  # nothing in effect before the delay
    assert thrust[6:14] == [10.0] * 8  # 0.25 * 40 N from t = 6 ms
    assert thrust[14:16] == [20.0] * 2  # the new one 6 ms after it was received at 8 ms


def test_truth_grid_starts_at_the_held_initial_state(tmp_path):
    srv = _server(tmp_path, scenario="config/scenarios/b.yaml")
    for _ in range(10):  # before mission start: time passes, the state does not
        srv.tick += srv.clock.substeps
    assert srv.plant.state == load_scenario_world("config/scenarios/b.yaml").initial_state
    _start_mission(srv)
    srv._integrate_period()
    srv.truth.close()
    rows = list(csv.DictReader(open(tmp_path / "truth.csv")))
    assert [r["t_s"] for r in rows] == ["0.000000", "0.001000", "0.002000", "0.003000"]
    assert rows[0]["time_boot_ms"] == "40"
    assert (float(rows[0]["x_m"]), float(rows[0]["y_m"]), float(rows[0]["vx_m_s"])) == (0.0, -3.0, 2.0)
    # moving at 2 m/s from t = 0, and θ = +π/2 tilts the 10 N of thrust toward +x: x = 2 t + ½ 10 t²
    assert float(rows[1]["x_m"]) == pytest.approx(2 * 0.001 + 0.5 * 10.0 * 0.001**2, abs=1e-9)
