"""Issue 19: seven small defects, one or more tests each (each failed before its fix)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from sim_vehicle.config import load_scenario_world, load_vehicle_config
from sim_vehicle.errors import VehicleConfigError
from sim_vehicle.server import VehicleServer
from sim_vehicle.truth import COLUMNS_3D, TruthLog

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ 1. a landing is not a crash


def _landing_scenario(tmp_path: Path) -> Path:
    """Scenario (a) with the ground 3 m below the (level) start, so that LAND reaches it in a few seconds."""
    text = (REPO / "config/scenarios/a.yaml").read_text()
    text = text.replace("theta_rad: -1.5707963267948966", "theta_rad: 0.0").replace("ground_y_m: -10.0",
                                                                                    "ground_y_m: -3.0")
    assert "ground_y_m: -3.0" in text and "theta_rad: 0.0" in text
    p = tmp_path / "land.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("vehicle_yaml", ["config/vehicle.yaml", "config/vehicle_3d.yaml",
                                          "config/vehicle_ardupilot.yaml"])
def test_a_landing_through_the_autopilots_own_land_is_not_a_collision(tmp_path, vehicle_yaml):
    cfg = load_vehicle_config(REPO / vehicle_yaml)  # the shipped values, not test values
    srv = VehicleServer(cfg, load_scenario_world(_landing_scenario(tmp_path)), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids, COLUMNS_3D if srv.dynamics_3d else ())
    srv.endpoints = []
    ap = srv.autopilot
    t = srv.vehicle_time_s
    assert ap.command_arm(True, False, t(), False) == 0
    assert ap.setpoint(t(), 0.0, 0.0, 0.0, 0.3, 128)
    if srv.ardupilot:
        assert ap.command_mode_ardupilot(4, t()) == 0  # GUIDED
    else:
        assert ap.command_mode("OFFBOARD", t()) == 0
    ap.mission_start_pending, ap.mission_started = False, True
    srv.mission_start_tick = srv.tick
    for _ in range(100):  # 0.4 s offboard with low thrust (descending at ~2 m/s), then the autopilot's own
        ap.setpoint(t(), 0.0, 0.0, 0.0, 0.1, 128)  # LAND (as end_action: land asks): it brakes to land speed
        ap.update(t(), srv.plant.on_ground)
        srv._integrate_period()
    if srv.ardupilot:
        assert ap.command_mode_ardupilot(9, t()) == 0  # LAND
    else:
        assert ap.command_mode("LAND", t()) == 0
    vys = [srv.plant.vy if not srv.dynamics_3d else -srv.plant.vd]
    for _ in range(250 * 20):  # what step_period does, without the sockets
        ap.update(t(), srv.plant.on_ground)
        srv._integrate_period()
        vys.append(srv.plant.vy if not srv.dynamics_3d else -srv.plant.vd)
        if not ap.armed:
            break
    assert srv.plant.on_ground and not ap.armed  # touched down and disarmed itself
    assert min(r for r in vys) < -1.5 * cfg.autopilot.land_speed_m_s  # LAND began faster than land speed
    s = srv.summary()
    assert s["max_ground_impact_speed_m_s"] == pytest.approx(cfg.autopilot.land_speed_m_s, rel=0.05)
    assert s["ground_impacts"] == 0 and s["collided"] is False, s


def test_vehicle_config_needs_room_between_land_and_impact_speed(tmp_path):
    p = tmp_path / "v.yaml"
    p.write_text("ground: {impact_speed_m_s: 1.0}\nautopilot: {land_speed_m_s: 1.0}\n")
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle_config(p)
    msg = str(e.value)
    assert "ground.impact_speed_m_s" in msg and "autopilot.land_speed_m_s" in msg and str(p) in msg
    p.write_text("ground: {impact_speed_m_s: 3.0}\nautopilot: {land_speed_m_s: 1.0}\n")
    assert load_vehicle_config(p).ground_impact_speed_m_s == 3.0


# ------------------------------------------------------------------ 2. companion simulate and the ground


def _scenario_with_ground(tmp_path: Path, ground_y_m: float) -> Path:
    text = (REPO / "config/scenarios/a.yaml").read_text().replace("ground_y_m: -10.0", f"ground_y_m: {ground_y_m}")
    assert f"ground_y_m: {ground_y_m}" in text
    p = tmp_path / "a_ground.yaml"
    p.write_text(text)
    return p


def test_simulate_stops_the_vehicle_at_the_ground(tmp_path):
    from companion.config.controller import load_controller_config
    from companion.config.scenario import load_scenario
    from companion.lab.simulate import run_scenario

    cfg = load_controller_config(REPO / "config/controller.yaml")
    # scenario (a) starts on its side at y = 0 and drops before it climbs: with the ground at y = 0 it must
    # stay on it (it fell to y = -0.576 m before), as the bundled vehicle does
    res = run_scenario(load_scenario(_scenario_with_ground(tmp_path, 0.0)), cfg)
    s = res.summary
    y, t = res.trace.state[:, 1], res.trace.t_s
    assert y.min() >= 0.0 and (y[t > 0.05] == 0.0).any()  # held on the ground for a while, never below it
    assert s["ground_y_m"] == 0.0 and s["ground_contacts"] == 0  # it starts on the ground: no touchdown
    assert s["min_clearance_m"] > 0.0
    # the ground 0.3 m below the start: it drops onto it at about free-fall speed (sqrt(2 g 0.3) = 2.43 m/s),
    # faster than the vehicle's impact speed (2 m/s), so the touchdown is an impact and a collision there too
    low = run_scenario(load_scenario(_scenario_with_ground(tmp_path, -0.3)), cfg).summary
    assert low["ground_contacts"] == 1 and low["ground_impacts"] == 1 and low["collided"] is True
    assert 2.0 < low["max_ground_impact_speed_m_s"] <= (2 * 9.81 * 0.3) ** 0.5 + 1e-6
    # with the shipped ground (10 m below) nothing touches it
    far = run_scenario(load_scenario(REPO / "config/scenarios/a.yaml"), cfg).summary
    assert far["ground_contacts"] == 0 and far["ground_impacts"] == 0 and far["ground_y_m"] == -10.0


def test_simulate_ground_contact_is_the_vehicles():
    """The same drop (motors off, sideways speed) in the bundled vehicle's plant and in simulate's model."""
    from companion.lab.simulate import GroundContact
    from companion.model.dynamics import rk4_step_tuple
    from companion.config.controller import load_controller_config
    from sim_vehicle.config import VehicleConfig
    from sim_vehicle.physics import Plant, PlantParams

    model = load_controller_config(REPO / "config/controller.yaml").model
    x0 = (0.0, 1.0, 0.2, 3.0, 0.5, 0.0)
    plant = Plant(PlantParams.from_config(VehicleConfig()), x0, ground_y_m=0.0, ground_impact_speed_m_s=2.0)
    gc = GroundContact(0.0, impact_speed_m_s=2.0, y_m=x0[1])
    x = x0
    for _ in range(1000):
        plant.step(0.001, 0.0, 0.0, motors_on=False)
        x = gc.apply(rk4_step_tuple(x, 0.0, 0.0, 0.001, model))
    assert plant.on_ground and gc.on_ground
    assert x[1] == plant.y == 0.0 and x[3] == plant.vx == 0.0 and x[4] == plant.vy == 0.0
    assert x[0] == pytest.approx(plant.x, abs=1e-9)
    assert gc.max_impact_speed_m_s == pytest.approx(plant.max_impact_speed_m_s, abs=1e-9)
    assert gc.impacts == plant.ground_impacts == 1 and gc.contacts == 1


# ------------------------------------------------------------------ 4. target_system 0 is a broadcast


@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
@pytest.mark.parametrize("path", ["set_mode", "command_long"])
@pytest.mark.parametrize("target", [0, 1, 7])
def test_mode_change_addressed_to_broadcast_or_us_is_taken_and_to_another_system_ignored(
        tmp_path, profile, path, target):
    from dataclasses import replace

    from pymavlink.dialects.v20 import common as mavlink2

    from sim_vehicle.config import AutopilotConfig, VehicleConfig

    cfg = replace(VehicleConfig(), autopilot=replace(AutopilotConfig(), profile=profile))
    srv = VehicleServer(cfg, load_scenario_world(REPO / "config/scenarios/a.yaml"), [], tmp_path)
    srv.truth = TruthLog(tmp_path, srv.world.ids)
    srv.endpoints = []
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    # LAND: PX4 AUTO.LAND (main 4, sub 6) or ArduCopter mode 9
    custom = (4 << 16) | (6 << 24) if profile == "px4" else 9
    if path == "set_mode":
        msg = enc.set_mode_encode(target, 1, custom)  # base_mode 1: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    elif profile == "px4":
        msg = enc.command_long_encode(target, 0, 176, 0, 1, 4, 6, 0, 0, 0, 0)
    else:
        msg = enc.command_long_encode(target, 0, 176, 0, 1, 9, 0, 0, 0, 0, 0)
    srv._dispatch(mavlink2.MAVLink(None).parse_buffer(msg.pack(enc))[0])
    acks = [m for m in (mavlink2.MAVLink(None).parse_buffer(b"".join(srv._batch.parts)) or [])
            if m.get_type() == "COMMAND_ACK"]
    if target in (0, 1):  # 0: broadcast (MAVLink's convention), 1: this vehicle
        assert srv.autopilot.mode == "LAND" and [a.result for a in acks] == [0]
    else:
        assert srv.autopilot.mode == "HOLD" and acks == [] and srv.commands.ignored_messages == 1


# ------------------------------------------------------------------ 5. sim-vehicle on a taken port


@pytest.mark.parametrize("kind", ["udpin", "tcpin", "gcs"])
def test_sim_vehicle_on_a_taken_port_says_so_in_one_line_and_exits_8(tmp_path, kind):
    import socket
    import subprocess
    import sys

    from sim_vehicle.cli import EXIT_LINK

    assert EXIT_LINK == 8  # the companion's code for a taken port (README's exit-code list)
    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcpin" else socket.SOCK_DGRAM)
    try:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        if kind == "tcpin":
            busy.listen()
        url = f"{'tcpin' if kind == 'tcpin' else 'udpin'}:127.0.0.1:{port}"
        args = ["--connect", url] if kind != "gcs" else ["--connect", "udpout:127.0.0.1:9", "--gcs", url]
        out = tmp_path / "out"
        r = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "--scenario", str(REPO / "config/scenarios/a.yaml"),
                            "--out", str(out), *args], capture_output=True, text=True, timeout=120, cwd=REPO)
    finally:
        busy.close()
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 8, r.stderr
    assert len(lines) == 1 and url in lines[0] and "in use" in lines[0], r.stderr
    assert "stopped" not in r.stderr and r.stdout == ""
    assert not (out / "truth_summary.json").exists() and not (out / "truth.csv").exists()  # nothing flew


# ------------------------------------------------------------------ 7. δ is the δ of the input sent


class _Recording:
    """Wraps a QP backend: records each problem; ``push_m`` moves the returned M by that much (a solver
    answer just outside the moment bound, which the controller clips before sending)."""

    def __init__(self, inner, push_m=0.0):
        self.inner, self.push_m, self.problems = inner, push_m, []

    def solve(self, problem):
        self.problems.append(problem)
        sol = self.inner.solve(problem)
        if self.push_m:
            from companion.control.qp import min_slack

            m = sol.moment_nm + self.push_m
            sol = sol._replace(moment_nm=m, slack=min_slack(problem, m))  # the solver's own (F, M, δ)
        return sol


def _controller_and_problem(backend, push_m):
    from companion.config.scenario import BarrierConfig, SigmaConfig
    from companion.control.barrier import ObstacleState
    from companion.control.controller import SequentialController
    from companion.control.settings import ControllerConfig

    cfg = ControllerConfig()
    ctrl = SequentialController(cfg.model, cfg, [BarrierConfig(1.5, SigmaConfig("sigma1", 0.4, 1.0, 0.0))],
                                backend=backend)
    ctrl.backend = _Recording(ctrl.backend, push_m)
    return ctrl, cfg


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_reported_slack_is_that_of_the_clipped_input_sent(backend):
    from companion.control.barrier import ObstacleState
    from companion.control.controller import StepStatus
    from companion.control.qp import min_slack
    from companion.control.reference import RefSample

    ctrl, cfg = _controller_and_problem(backend, push_m=0.0)
    # pitched 1 rad and spinning away from a level reference: the orientation CLF wants more than M_max
    x = (0.0, 0.0, 1.0, 0.0, 0.0, 3.0)
    ref = RefSample((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    far = [ObstacleState("far", (20.0, 20.0), radius_m=1.0)]
    res = ctrl.step(0.0, x, ref, far)
    assert res.status is StepStatus.SOLVED and abs(res.moment_nm) == cfg.model.max_moment_nm
    pb = ctrl.backend.problems[-1]
    assert res.clf_slack == min_slack(pb, res.moment_nm) and res.clf_slack > 0.0
    # a solver answer 0.5 N m beyond the bound, with its own δ: the controller clips M to the bound and must
    # report the δ of the clipped M it sends, not the solver's
    ctrl2, _ = _controller_and_problem(backend, push_m=math.copysign(0.5, res.moment_nm))
    res2 = ctrl2.step(0.0, x, ref, far)
    pb2 = ctrl2.backend.problems[-1]
    assert res2.status is StepStatus.SOLVED and not res2.fallback and res2.moment_nm == res.moment_nm
    solver_slack = min_slack(pb2, res.moment_nm + math.copysign(0.5, res.moment_nm))
    assert res2.clf_slack == min_slack(pb2, res2.moment_nm)
    assert abs(res2.clf_slack - solver_slack) > 1e-3  # the two differ: the test can tell them apart


# ------------------------------------------------------------------ 6. σ's rule over the whole radius profile


def _scenario_with_radius_profile(tmp_path: Path, rate: float, accel: float, name: str = "r.yaml") -> Path:
    text = (REPO / "config/scenarios/a.yaml").read_text()
    old = "    radius_m: 1.5\n"
    assert text.count(old) == 1
    text = text.replace(old, f"    radius_m: 1.5\n    radius_rate_m_s: {rate}\n    radius_accel_m_s2: {accel}\n")
    p = tmp_path / name
    p.write_text(text)
    return p


def test_sigma_rule_is_checked_where_a_shrinking_radius_is_smallest(tmp_path):
    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario

    # (a): beta 1.5, sigma k1 = 1.0; b(0) = 1.5 m gives (beta-1) b^2 = 1.125 > 1 (fine at start), but shrinking
    # at 0.05 m/s the radius is 0.9 m at the end (t = 12 s): (beta-1) b^2 = 0.405 < k1
    p = _scenario_with_radius_profile(tmp_path, -0.05, 0.0)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and "obstacles[0].sigma.k1" in msg and "'disk'" in msg
    assert "t = 12" in msg and "b = 0.9 m" in msg and "0.405" in msg, msg


def test_sigma_rule_is_checked_at_an_interior_minimum_of_the_radius(tmp_path):
    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario, radius_minimum

    # b(t) = 1.5 - 0.5 t + 0.1 t^2: smallest at t = 2.5 s (b = 0.875 m), back to 1.5 + ... at both ends
    assert radius_minimum(1.5, -0.5, 0.2, 12.0) == pytest.approx((2.5, 0.875))
    assert radius_minimum(1.5, 0.5, 0.0, 12.0) == (0.0, 1.5)
    assert radius_minimum(1.5, -0.05, 0.0, 12.0) == pytest.approx((12.0, 0.9))
    assert radius_minimum(1.5, 0.0, -0.02, 12.0) == pytest.approx((12.0, 1.5 - 0.01 * 144))
    p = _scenario_with_radius_profile(tmp_path, -0.5, 0.2)
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert "t = 2.5" in str(e.value) and "b = 0.875 m" in str(e.value), str(e.value)
    # the radius reaching zero is refused as such
    with pytest.raises(ConfigError) as e:
        load_scenario(_scenario_with_radius_profile(tmp_path, -0.2, 0.0, "zero.yaml"))
    assert "radius" in str(e.value) and "t = 7.5" in str(e.value), str(e.value)


def test_a_growing_radius_passes_and_simulate_flies_the_profile(tmp_path):
    from companion.config.controller import load_controller_config
    from companion.config.scenario import load_scenario
    from companion.control.reference import obstacle_state_from_scenario
    from companion.lab.simulate import run_scenario

    sc = load_scenario(_scenario_with_radius_profile(tmp_path, 0.02, 0.0))
    ob = obstacle_state_from_scenario(sc.obstacles[0], 10.0)
    assert (ob.radius_m, ob.radius_rate_m_s, ob.radius_accel_m_s2) == pytest.approx((1.7, 0.02, 0.0))
    s = run_scenario(sc, load_controller_config(REPO / "config/controller.yaml")).summary
    assert s["min_clearance_m"] > 0.0 and not s["collided"]


def test_a_changing_radius_is_refused_where_it_is_not_modelled(tmp_path):
    import subprocess
    import sys

    p = _scenario_with_radius_profile(tmp_path, 0.02, 0.0)
    with pytest.raises(VehicleConfigError) as e:
        load_scenario_world(p)
    assert "obstacles[0].radius_rate_m_s" in str(e.value) and "constant radii" in str(e.value)
    assert load_scenario_world(_scenario_with_radius_profile(tmp_path, 0.0, 0.0, "z.yaml")).obstacles[0].radius_m == 1.5
    r = subprocess.run([sys.executable, "-m", "companion", "fly", "--connect", "udpin:127.0.0.1:9", "--scenario",
                        str(p), "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 3 and "radius_rate_m_s = 0.02" in r.stderr and "'disk'" in r.stderr, r.stderr


# ------------------------------------------------------------------ 3. lockstep flights repeat exactly


def _mission_rows(out: Path, duration_s: float) -> tuple[list[str], list[list[str]]]:
    import csv

    with open(out / "vehicle" / "truth.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    it, ib = header.index("t_s"), header.index("time_boot_ms")
    # mission time 0 .. duration_s; time_boot_ms (vehicle time since boot) is left out: it includes the
    # wall-clock start-up before the first setpoint, and the rows after the mission end when the demo stops
    # the vehicle (a signal, at a wall-clock time)
    keep = [[c for i, c in enumerate(r) if i != ib] for r in body if float(r[it]) <= duration_s + 1e-9]
    return [c for i, c in enumerate(header) if i != ib], keep


@pytest.mark.xdist_group("lockstep_a")  # shares tests/conftest.py's lockstep_a flights (one worker)
@pytest.mark.timeout(1800)
def test_two_lockstep_flights_with_the_same_seed_have_identical_truth(lockstep_a):
    import json

    # two `companion demo` commands, seed 3, with a generous lockstep timeout: on a loaded machine the
    # start-up's pauses must not let the vehicle go on without the companion's answer (a lockstep timeout is
    # the one thing that breaks the repetition); flown once per session (tests/conftest.py, LockstepFlights)
    runs = [lockstep_a.cli(i)[0] for i in (1, 2)]
    for out in runs:
        s = json.loads((out / "vehicle" / "truth_summary.json").read_text())
        assert s["lockstep_timeouts"] == 0 and s["time_mode"] == "lockstep"
    h1, r1 = _mission_rows(runs[0], 12.0)
    h2, r2 = _mission_rows(runs[1], 12.0)
    assert h1 == h2 and len(r1) == len(r2) == 12001
    diff = [i for i, (a, b) in enumerate(zip(r1, r2)) if a != b]
    assert not diff, f"first differing row {diff[0]}: {r1[diff[0]]} vs {r2[diff[0]]} ({len(diff)} rows differ)"


def test_noise_stream_row_is_a_function_of_the_seed_and_index_alone():
    import numpy as np

    from sim_vehicle.sensors import NoiseStream

    sigma = np.array([1.0, 2.0, 3.0])
    seq = np.random.SeedSequence(5)
    ref = (np.random.default_rng(seq).standard_normal((3000, 3)) * sigma).tolist()
    s = NoiseStream(seq, sigma)
    for j in (0, 1, 2500, 7, 2047, 2048, 2999):  # forward, far forward (next block), back (restart)
        assert list(s.at(j)) == ref[j]


@pytest.mark.parametrize("cfg_path", ["config/vehicle.yaml", "config/vehicle_3d.yaml"])
def test_pre_mission_noise_after_an_in_period_timesync_does_not_depend_on_the_start_up_length(tmp_path, cfg_path):
    cfg = load_vehicle_config(REPO / cfg_path)
    seen = []
    for pre_periods in (17, 400):  # how long the wall-clock start-up before the first setpoint took
        srv = VehicleServer(cfg, load_scenario_world(REPO / "config/scenarios/a.yaml"), [], tmp_path, seed=4)
        for _ in range(pre_periods):
            srv.streams.measure()
            srv.tick += srv.substeps
        # a TIMESYNC request naming the period it arrives in anchors the noise; one naming another does not
        from types import SimpleNamespace

        srv.commands._on_timesync(SimpleNamespace(tc1=0, ts1=(srv.time_boot_ms() - 4) * 1_000_000))
        assert srv.streams.noise_anchor_tick is None
        srv.commands._on_timesync(SimpleNamespace(tc1=0, ts1=srv.time_boot_ms() * 1_000_000))
        assert srv.streams.noise_anchor_tick == srv.tick
        srv.tick += srv.substeps  # the next period is the first one after the anchor
        rows = []
        for _ in range(50):
            rows.append(srv.streams.measure())
            srv.streams.measure()  # a second measurement in the same period (REQUEST_MESSAGE) repeats its noise
            assert srv.streams.measure() == rows[-1]
            srv.tick += srv.substeps
        seen.append(rows)
    assert seen[0] == seen[1]
    # the noise is there: consecutive periods differ
    assert seen[0][0] != seen[0][1]


def test_the_vehicle_s_timesync_clock_is_exact_at_every_period_start():
    """Session 5: the TIMESYNC reply's tc1 was int(tick * dt * 1e9), 1 ns short of the period's time for about
    1 % of the periods at 1 kHz (tick 4100: 4099999999 ns). The vehicle then anchored its pre-mission noise on a
    request that the companion did not count as answered in its period (round trip 0), so the two sides could
    restart at different periods. Now every period start, at the shipped rates and others, is time_boot_ms in ns."""
    from sim_vehicle.clock import VehicleClock

    assert int(4100 * (1.0 / 1000.0) * 1e9) == 4_099_999_999  # what the old reply sent
    for physics_hz, substeps in ((1000.0, 4), (1000.0, 1), (2000.0, 8), (500.0, 2)):
        clock = VehicleClock(physics_hz, substeps)
        for period in range(0, 60_000, 7):
            clock.tick = period * substeps
            assert clock.time_boot_ns() == clock.time_boot_ms() * 1_000_000, (physics_hz, clock.tick)
    clock = VehicleClock(1000.0, 4)
    clock.tick = 4101  # between two milliseconds' grid points it is still rounded, never truncated
    assert clock.time_boot_ns() == 4_101_000_000


def test_a_lockstep_vehicle_that_was_not_run_still_waits_for_a_client_in_step():
    """Session 6: the two-process lockstep vehicle judged the stream lost when no setpoint had come for
    ``stream_loss_s`` (0.5 s) of wall clock, counted from when the vehicle read the last one. A vehicle that was
    itself not run that long between a setpoint and its next wait (a loaded machine) then ended that period at
    once without its setpoint, uncounted, and paced the next ones. A client that answered the last period is in
    step: the next period still waits for its setpoint. A client that missed one is judged by the wall clock."""
    from sim_vehicle.clock import Pacer, TimeMode

    wall = [100.0]
    pacer = Pacer(TimeMode(lockstep=True), 0.004, 10.0, 0.0, 0.5, lambda: wall[0])
    polls: list[float] = []

    def poll_delivering(t_ms, after_polls):
        def poll(timeout_s):
            polls.append(timeout_s)
            wall[0] += 0.001
            if len(polls) >= after_polls:
                pacer.setpoint_accepted(t_ms)
        return poll

    pacer.expect(4)
    pacer.setpoint_accepted(4)  # answered at once
    pacer.wait(lambda: None, poll_delivering(4, 1), lambda: False)
    assert pacer.answered
    wall[0] += 0.7  # the vehicle is not run for 0.7 s before its next period's wait
    polls.clear()
    pacer.expect(8)
    pacer.wait(lambda: None, poll_delivering(8, 2), lambda: False)  # the setpoint comes with the second poll
    assert pacer.answered and pacer.timeouts == 0, "the period ended without its setpoint"
    assert len(polls) == 2 and polls[0] > 1.0  # it waited (blocking, up to the lockstep timeout), not paced
    # a period whose setpoint never came (the client stopped): timed out, counted; from then on the wall clock
    # decides again, and 10 s after the last setpoint the stream is lost: the next period is paced
    pacer.expect(12)
    pacer.wait(lambda: None, lambda timeout_s: wall.__setitem__(0, wall[0] + timeout_s), lambda: False)
    assert not pacer.answered and pacer.timeouts == 1
    polls.clear()
    pacer.expect(16)
    pacer.wait(lambda: None, poll_delivering(999, 10**9), lambda: False)
    assert pacer.timeouts == 1 and polls and max(polls) < 0.01  # paced: no lockstep wait


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_a_vehicle_stall_before_the_mission_does_not_change_the_two_process_lockstep_flight(tmp_path,
                                                                                             monkeypatch):
    """Session 6: two-process lockstep flights (the demo's, forked as the campaign does) of scenario (a) for 1 s,
    seed 3, first as they come, then with two injected stalls after the held restart: the vehicle is not run for
    0.7 s (wall) just before its 10th period after the noise anchor, and the companion sleeps 30 ms before it
    answers that period. Before the fix the vehicle judged the stream lost (no setpoint for 0.5 s of its wall
    clock), ended that period without waiting and paced the next ones, so the companion found 8 periods at once
    and skipped them: its held estimate, and the mission, differed from mission row 8 on (session 5's symptom),
    with no lockstep timeout. Both flights must give identical mission truth."""
    import time

    import yaml

    from companion.config import load_scenario
    from companion.lab.spawn import preload
    from companion.runtime.flight import FlightRunner

    scen = yaml.safe_load((REPO / "config/scenarios/a.yaml").read_text())
    scen["duration_s"] = 1.0
    path = tmp_path / "a_short.yaml"
    path.write_text(yaml.safe_dump(scen))
    sc = load_scenario(path)
    vcfg = tmp_path / "vehicle.yaml"
    vcfg.write_text("timing:\n  lockstep_timeout_s: 10.0\n")
    stall = [False]
    after_periods = 10
    step, answer = VehicleServer.step_period, FlightRunner._answer

    def stalled_step(self):  # in the forked vehicle
        a = self.streams.noise_anchor_tick
        if stall[0] and a is not None and self.clock.tick == a + after_periods * self.clock.substeps:
            time.sleep(0.7)
        return step(self)

    def slow_answer(self, sample, *args, **kwargs):  # in the forked companion: its restart is 1 period after the anchor
        if stall[0] and self.held_restart_ms is not None \
                and sample.time_boot_ms == self.held_restart_ms + (after_periods - 1) * self._period_ms:
            time.sleep(0.03)
        return answer(self, sample, *args, **kwargs)

    monkeypatch.setattr(VehicleServer, "step_period", stalled_step)
    monkeypatch.setattr(FlightRunner, "_answer", slow_answer)
    preload()
    (h1, r1), (h2, r2) = _fly_plain_and_stalled(stall, path, sc, vcfg, tmp_path)
    assert h1 == h2 and len(r1) == len(r2) == 1001
    diff = [i for i, (a, b) in enumerate(zip(r1, r2)) if a != b]
    assert not diff, f"first differing row {diff[0]}: {r1[diff[0]]} vs {r2[diff[0]]} ({len(diff)} rows differ)"


@pytest.mark.integration
@pytest.mark.timeout(900)
def test_an_in_period_timesync_in_a_paced_period_does_not_anchor_the_noise(tmp_path, monkeypatch):
    """Session 6: before its stream is in step the lockstep vehicle is paced by the wall clock, and it answered a
    TIMESYNC that came in the period it names with a round trip of 0 and anchored its pre-mission noise there.
    But a paced period ends at its deadline: when the setpoint came after it, the vehicle ran on, the companion
    found several periods at once and restarted its held estimate at the newest, two or more periods after the
    anchor instead of one (a natural run: anchor 4, restart 12). The held estimate, and the flight, then differed.
    Injected here in forked two-process flights of (a) for 1 s, seed 3: the vehicle sleeps 0.1 s in each period
    before the first setpoint (so that the companion's first answer comes in its period), and the companion
    sleeps 0.25 s between its first TIMESYNC request and its first setpoint. Now a lockstep vehicle's clock runs
    in a paced period (the reply says how far), so only a request that comes while it waits for the setpoint
    gives a round trip of 0 and anchors the noise. The mission truth must be the plain flight's."""
    import time

    import yaml

    from companion.config import load_scenario
    from companion.lab.spawn import preload
    from companion.runtime.flight import FlightRunner
    from sim_vehicle.clock import Pacer

    scen = yaml.safe_load((REPO / "config/scenarios/a.yaml").read_text())
    scen["duration_s"] = 1.0
    path = tmp_path / "a_short.yaml"
    path.write_text(yaml.safe_dump(scen))
    sc = load_scenario(path)
    vcfg = tmp_path / "vehicle.yaml"
    vcfg.write_text("timing:\n  lockstep_timeout_s: 10.0\n")
    stall = [False]
    wait, timesync = Pacer.wait, FlightRunner._maybe_timesync

    def slow_wait(self, *args, **kwargs):  # in the forked vehicle, before the first setpoint
        if stall[0] and self.last_setpoint_wall is None:
            time.sleep(0.1)
        return wait(self, *args, **kwargs)

    def late_setpoint(self, t_ms):  # in the forked companion: its first request, then a pause, then the setpoint
        sent = self.timesync_sent
        timesync(self, t_ms)
        if stall[0] and self.first_setpoint_ms is None and self.timesync_sent > sent:
            time.sleep(0.25)

    monkeypatch.setattr(Pacer, "wait", slow_wait)
    monkeypatch.setattr(FlightRunner, "_maybe_timesync", late_setpoint)
    preload()
    (h1, r1), (h2, r2) = _fly_plain_and_stalled(stall, path, sc, vcfg, tmp_path, held_restart=True)
    assert h1 == h2 and len(r1) == len(r2) == 1001
    diff = [i for i, (a, b) in enumerate(zip(r1, r2)) if a != b]
    assert not diff, f"first differing row {diff[0]}: {r1[diff[0]]} vs {r2[diff[0]]} ({len(diff)} rows differ)"


def _fly_plain_and_stalled(stall: list, path, sc, vcfg, tmp_path, held_restart: bool = False) -> list:
    """The two forked lockstep flights of the stall tests, seed 3: without the injected stall, then with it
    (``stall[0]``); each must end cleanly with no lockstep timeout (and, with ``held_restart``, restart its held
    estimate). Returns their mission rows (header, rows) in that order."""
    from companion.lab.demo import DemoOptions, run_demo
    from companion.lab.spawn import fork_popen

    rows = []
    for name, stalled in (("plain", False), ("stalled", True)):
        stall[0] = stalled
        opts = DemoOptions(scenario_path=path, out_dir=tmp_path / name, seed=3, vehicle_config=vcfg, plots=False)
        opts.spawn = fork_popen
        res = run_demo(opts, sc)
        assert res.companion_exit == 0 and res.vehicle_exit == 0, res.summary.get("companion_exit_reason")
        assert res.summary["vehicle"]["lockstep_timeouts"] == 0
        if held_restart:
            log = (tmp_path / name / "companion.log").read_text()
            assert "held estimate restarted" in log, "flew without the held restart"
        rows.append(_mission_rows(tmp_path / name, sc.duration_s))
    return rows
