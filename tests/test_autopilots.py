"""Issue 8 end to end: the companion against the bundled vehicle's 3D mode, in both autopilot personalities.

Real processes on loopback (UDP for PX4, TCP for ArduPilot, as their SITLs serve them). Every safety and
out-of-plane figure is the vehicle's ground truth (truth_summary.json / truth.csv); the hover-thrust estimate is
the companion's own figure, compared with the true hover thrust of the vehicle's thrust curve.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib

import pytest
import yaml

from companion.config import load_scenario
from companion.lab.demo import DemoOptions, run_demo
from companion.estimation.hover import thrust_curve_inverse
from companion.exit_codes import ExitCode

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCEN_A = ROOT / "config" / "scenarios" / "a.yaml"
pytestmark = [pytest.mark.integration]

# the bundled 3D vehicle: F = 40 N * ((1 - k) u + k u^2), k = 0.3, m = 1 kg: the thrust that holds hover
TRUE_HOVER = thrust_curve_inverse(1.0 * 9.81 / 40.0, 0.3)


def _yaml(path: pathlib.Path, out: pathlib.Path, edits: dict) -> pathlib.Path:
    data = yaml.safe_load(path.read_text())
    for dotted, value in edits.items():
        d = data
        *head, last = dotted.split(".")
        for k in head:
            d = d.setdefault(k, {})
        d[last] = value
    out.write_text(yaml.safe_dump(data))
    return out


def _truth(out: pathlib.Path) -> list[dict]:
    with (out / "vehicle" / "truth.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.timeout(240)
def test_scenario_a_against_the_3d_vehicle_with_a_lateral_gust_and_a_wrong_hover_thrust(tmp_path):
    """PX4 profile, 3D vehicle: a 2 N lateral gust for 1 s (2 m/s² on 1 kg), an initial roll of 0.1 rad, a yaw
    error of 0.1 rad and 0.2 m off the plane; the companion's hover thrust 20 % high. Bounds reached (README):
    |lateral| ≈ 0.19 m, |roll| ≈ 0.18 rad."""
    vcfg = _yaml(ROOT / "config" / "vehicle_3d.yaml", tmp_path / "v.yaml", {
        "dynamics_3d.gust": {"force_n": 2.0, "start_s": 2.0, "duration_s": 1.0},
        "dynamics_3d.initial_roll_rad": 0.1, "dynamics_3d.initial_yaw_error_rad": 0.1,
        "dynamics_3d.initial_lateral_m": 0.2,
    })
    ccfg = _yaml(ROOT / "config" / "companion_3d.yaml", tmp_path / "c.yaml",
                 {"thrust_map.hover_thrust": round(1.2 * TRUE_HOVER, 4)})
    # a 20 % high hover thrust means a thrust map that believes it delivers only 32.6 N at full command:
    # `companion fly` refuses a model limit above that (one actuator envelope), so the model says 32.5 N
    ctl = _yaml(ROOT / "config" / "controller.yaml", tmp_path / "ctl.yaml", {"model.max_thrust_n": 32.5})
    sc = load_scenario(SCEN_A)
    res = run_demo(DemoOptions(SCEN_A, tmp_path / "run", vehicle_config=vcfg, companion_config=ccfg,
                               controller_config=ctl, timeout_s=200), sc)
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    truth = res.summary["vehicle"]
    assert truth["dynamics"] == "3d" and truth["autopilot"] == "px4"
    assert truth["min_clearance_m"] > 0.5 and not truth["collided"]  # in the plane: (a) reaches ~0.76 m
    assert truth["max_abs_lateral_m"] < 0.3
    assert truth["max_abs_roll_rad"] < 0.3
    assert truth["max_abs_heading_error_rad"] < 0.15
    rows = _truth(tmp_path / "run")
    late = [r for r in rows if 12.0 <= float(r["t_s"]) <= sc.duration_s]
    assert max(abs(float(r["lateral_m"])) for r in late) < 0.02  # back on the plane after the gust
    assert max(abs(float(r["roll_rad"])) for r in late) < 0.03
    assert res.summary["final_error_m"] < 0.05
    comp = json.loads((tmp_path / "run" / "companion" / "summary.json").read_text())
    tm = comp["thrust_map"]
    assert tm["estimated"] and tm["hover_thrust_initial"] == pytest.approx(1.2 * TRUE_HOVER, rel=1e-3)
    assert tm["hover_thrust_final"] == pytest.approx(TRUE_HOVER, rel=0.02)
    assert tm["estimator_updates"] > 100


@pytest.mark.timeout(240)
def test_ardupilot_profile_over_tcp_in_a_rotated_plane(tmp_path):
    """ArduPilot personality over TCP (tcpin / tcp:), detected from the HEARTBEAT: GUID_OPTIONS read, GUIDED,
    scenario (a) flown in a plane at heading 0.5 rad, offset 1 m, configured on both sides."""
    vcfg = _yaml(ROOT / "config" / "vehicle_ardupilot.yaml", tmp_path / "v.yaml",
                 {"plane.heading_rad": 0.5, "plane.offset_m": 1.0})
    # ArduPilot's mixer linearises the thrust (MOT_THST_EXPO = the vehicle's curve): a linear map, hover m g / F_max
    # (exactly: a rounded-down hover thrust would deliver less than model.max_thrust_n = 40 N, refused at start)
    ccfg = _yaml(ROOT / "config" / "companion_3d.yaml", tmp_path / "c.yaml",
                 {"plane.heading_rad": 0.5, "plane.offset_m": 1.0, "thrust_map.curve_factor": 0.0,
                  "thrust_map.hover_thrust": 9.81 / 40.0})
    sc = load_scenario(SCEN_A)
    res = run_demo(DemoOptions(SCEN_A, tmp_path / "run", vehicle_config=vcfg, companion_config=ccfg, timeout_s=200,
                               transport="tcp"), sc)
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    truth = res.summary["vehicle"]
    assert truth["autopilot"] == "ardupilot" and truth["dynamics"] == "3d"
    assert truth["min_clearance_m"] > 0.5 and not truth["collided"]
    assert truth["max_abs_lateral_m"] < 0.05
    comp = json.loads((tmp_path / "run" / "companion" / "summary.json").read_text())
    assert comp["autopilot_profile"] == "ardupilot"
    # the personality publishes ArduPilot's default GUID_TIMEOUT of 3 s: longer than autopilot.ardupilot.
    # max_guid_timeout_s (0.5 s), so the companion set it to set_guid_timeout_s (0.3 s), confirmed by PARAM_VALUE
    assert comp["autopilot_params"] == {"GUID_OPTIONS": 8.0, "GUID_TIMEOUT": pytest.approx(0.3),
                                        "GUID_TIMEOUT_before": pytest.approx(3.0)}
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "switch to GUIDED" in log and "vehicle: GUIDED, armed" in log
    # the same point in NED on both sides: north/east of the truth are the plane's x rotated by 0.5 rad + offset
    r = _truth(tmp_path / "run")[-1]
    x, lat = float(r["x_m"]), float(r["lateral_m"])
    assert float(r["north_m"]) == pytest.approx(x * math.cos(0.5) - (1.0 + lat) * math.sin(0.5), abs=1e-6)
    assert float(r["east_m"]) == pytest.approx(x * math.sin(0.5) + (1.0 + lat) * math.cos(0.5), abs=1e-6)


@pytest.mark.timeout(120)
def test_ardupilot_without_the_thrust_option_is_refused_before_arming(tmp_path):
    vcfg = _yaml(ROOT / "config" / "vehicle_ardupilot.yaml", tmp_path / "v.yaml", {"autopilot.ardupilot_guid_options": 0})
    sc = load_scenario(SCEN_A)
    res = run_demo(DemoOptions(SCEN_A, tmp_path / "run", vehicle_config=vcfg,
                               companion_config=ROOT / "config" / "companion_3d.yaml", timeout_s=100, transport="tcp",
                               allow_companion_failure=True), sc)
    assert res.companion_exit == int(ExitCode.REFUSED)
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "GUID_OPTIONS = 0: bit 3 (value 8) is not set" in log and "param set GUID_OPTIONS 8" in log
    assert "-> arming" not in log
    vlog = (tmp_path / "run" / "vehicle.log").read_text()
    assert "armed at t_boot" not in vlog and res.summary["vehicle"]["mode_changes"] == 0  # never armed, never GUIDED


@pytest.mark.timeout(120)
def test_a_configured_profile_that_does_not_match_the_heartbeat_is_a_configuration_error(tmp_path):
    ccfg = _yaml(ROOT / "config" / "companion_3d.yaml", tmp_path / "c.yaml", {"autopilot.profile": "px4"})
    sc = load_scenario(SCEN_A)
    res = run_demo(DemoOptions(SCEN_A, tmp_path / "run", vehicle_config=ROOT / "config" / "vehicle_ardupilot.yaml",
                               companion_config=ccfg, timeout_s=100, transport="tcp", allow_companion_failure=True), sc)
    assert res.companion_exit == int(ExitCode.CONFIG)
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "autopilot.profile is 'px4' but the vehicle's HEARTBEAT says ArduPilot" in log
