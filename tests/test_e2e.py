"""End to end: the bundled vehicle and the companion as real processes over loopback UDP.

Every safety figure asserted here comes from the vehicle's ground truth (truth_summary.json / truth.csv),
never from the companion's estimate.
"""

from __future__ import annotations

import json
import math
import pathlib
import socket

import pytest

from companion.lab import demo as demo_cli
from companion.config import load_scenario
from companion.lab.demo import DemoError, DemoOptions, run_demo
from companion.exit_codes import ExitCode

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios"

pytestmark = [pytest.mark.integration]


def _fly(tmp_path, name, cbf=True):
    path = SCEN / f"{name}.yaml"
    sc = load_scenario(path)
    res = run_demo(DemoOptions(scenario_path=path, out_dir=tmp_path / name, cbf=cbf, timeout_s=150), sc)
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    s = res.summary
    assert s["clearance_source"] == "truth"
    truth = json.loads((tmp_path / name / "vehicle" / "truth_summary.json").read_text())
    assert s["min_clearance_m"] == truth["min_clearance_m"]
    return s


@pytest.mark.timeout(200)
def test_scenario_a_with_cbf_is_safe_and_settles(tmp_path):
    s = _fly(tmp_path, "a")
    assert s["min_clearance_m"] > 0.0 and not s["collided"]
    assert s["infeasible_steps"] == 0
    assert s["settle_time_s"] is not None and s["settle_time_s"] < load_scenario(SCEN / "a.yaml").duration_s
    assert s["final_error_m"] < 0.05
    assert (tmp_path / "a" / "summary.json").exists()
    assert list((tmp_path / "a" / "plots").glob("*.png"))
    # lockstep: the vehicle waits for each setpoint, so the measured round trip is zero and nothing is predicted
    comp = json.loads((tmp_path / "a" / "companion" / "summary.json").read_text())["latency_compensation"]
    assert comp["round_trip_samples"] > 0 and comp["max_compensated_periods"] == 0


@pytest.mark.timeout(200)
def test_scenario_a_baseline_enters_the_obstacle(tmp_path):
    s = _fly(tmp_path, "a", cbf=False)
    assert s["min_clearance_m"] < 0.0
    assert s["collided"]


# The end-to-end issue asks for 5 cm wherever the reference has stayed 1 m from every obstacle for 2 s.
# That is not reached, with perfect information either (README, "Scenarios"): the barrier brakes before the
# reference comes within 1 m (it caps the approach speed), and catching up after a detour of up to 2 m takes
# longer than 2 s at the position level's decay rate. The figures reached are reported; the bounds below are
# regression guards at those figures, not the 5 cm target. What does hold to 5 cm is tracking once caught up.
TRACKING_WHERE_SAFE_REGRESSION_M = {"b": 0.75, "c": 0.35}


@pytest.mark.timeout(200)
@pytest.mark.parametrize("name", ["b", "c"])
def test_tracking_scenarios_with_cbf_are_safe_and_track_where_safe(tmp_path, name):
    s = _fly(tmp_path, name)
    assert s["min_clearance_m"] > 0.0 and not s["collided"]
    assert s["infeasible_steps"] == 0
    assert s["tracking_safe_fraction"] > 0.1
    assert s["final_error_m"] < 0.05
    assert s["tracking_error_median_where_safe_m"] is not None  # reported; measured figures in the README
    assert s["tracking_error_where_safe_m"] < TRACKING_WHERE_SAFE_REGRESSION_M[name]


def test_demo_refuses_a_taken_port(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(DemoError, match=f"{port} is taken"):
            run_demo(
                DemoOptions(scenario_path=SCEN / "a.yaml", out_dir=tmp_path / "x", port=port),
                load_scenario(SCEN / "a.yaml"),
            )
        rc = demo_cli.main(["--port", str(port), "--out", str(tmp_path / "y")])
        assert rc == ExitCode.PROCESS


def test_demo_bad_scenario_is_a_config_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nduration_s: -1\n")
    assert demo_cli.main(["--scenario", str(bad), "--out", str(tmp_path / "o")]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert str(bad) in err and "duration_s" in err


@pytest.mark.timeout(60)
def test_demo_reports_a_child_that_dies(tmp_path):
    bad = tmp_path / "vehicle.yaml"
    bad.write_text("vehicle:\n  mass_kg: -1.0\n")
    with pytest.raises(DemoError, match="vehicle exited early with code 3") as ei:
        run_demo(
            DemoOptions(scenario_path=SCEN / "a.yaml", out_dir=tmp_path / "o", vehicle_config=bad, timeout_s=30),
            load_scenario(SCEN / "a.yaml"),
        )
    assert "mass_kg" in str(ei.value)  # the child's own error is passed on


@pytest.mark.timeout(300)
def test_scenario_c_hover_end_action_keeps_the_cbf_on_after_the_mission(tmp_path):
    """After (c) the disk keeps circling. With end_action hold the autopilot's hold (which knows no obstacle) is
    hit about 5.7 s later; with end_action hover the companion keeps flying the CBF controller at the reference's
    final point for hover_s, and the truth stays clear over the mission and the whole hover. Ground truth only."""
    import yaml

    path = SCEN / "c.yaml"
    sc = load_scenario(path)
    cfg = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    cfg["session"]["end_action"] = "hover"
    cfg["session"]["hover_s"] = 8.0
    hover_cfg = tmp_path / "companion_hover.yaml"
    hover_cfg.write_text(yaml.safe_dump(cfg))

    def truth_rows(out):
        import csv

        with (out / "vehicle" / "truth.csv").open() as fh:
            return [(float(r["t_s"]), float(r["clearance_m"]), r["mode"]) for r in csv.DictReader(fh)]

    res = run_demo(DemoOptions(scenario_path=path, out_dir=tmp_path / "hover", companion_config=hover_cfg,
                               timeout_s=200, linger_s=1.0, plots=False), sc)
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    rows = truth_rows(tmp_path / "hover")
    dur = sc.duration_s
    hover_rows = [c for t, c, _ in rows if dur < t <= dur + 8.0]
    assert len(hover_rows) > 7000  # the vehicle's 1 kHz truth covers the 8 s hover
    assert min(c for t, c, _ in rows if t <= dur + 8.0) > 0.0
    assert res.summary["vehicle"]["collided"] is False
    assert res.summary["min_clearance_after_mission_m"] is not None  # the companion logged its hover steps
    # the contrast, with the default hold: the vehicle holds at the end and the disk comes round into it
    res = run_demo(DemoOptions(scenario_path=path, out_dir=tmp_path / "hold", timeout_s=200, linger_s=9.0,
                               plots=False), sc)
    rows = truth_rows(tmp_path / "hold")
    assert min(c for t, c, _ in rows if t <= dur) > 0.0
    assert min(c for t, c, _ in rows if t > dur) < 0.0


@pytest.mark.timeout(300)
def test_scenario_c_park_end_action_hands_over_clear_of_the_disks_path(tmp_path):
    """end_action park: after (c) the companion flies, CBF on, to the point farthest from every position the
    disk was seen at, then holds there. The truth stays clear over the mission, the transit, and 9 s of the
    autopilot's hold afterwards (with end_action hold the disk hits the hold about 6 s after the mission)."""
    import csv

    import yaml

    path = SCEN / "c.yaml"
    sc = load_scenario(path)
    cfg = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text())
    cfg["session"]["end_action"] = "park"
    cfg["session"]["hover_s"] = 14.0
    park_cfg = tmp_path / "companion_park.yaml"
    park_cfg.write_text(yaml.safe_dump(cfg))
    res = run_demo(DemoOptions(scenario_path=path, out_dir=tmp_path / "park", companion_config=park_cfg,
                               timeout_s=250, linger_s=9.0, plots=False), sc)
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    comp = json.loads((tmp_path / "park" / "companion" / "summary.json").read_text())
    park = comp["park_point"]
    assert park is not None and park["clearance_m"] > 2.0
    with (tmp_path / "park" / "vehicle" / "truth.csv").open() as fh:
        rows = [(float(r["t_s"]), float(r["clearance_m"]), float(r["x_m"]), float(r["y_m"]), r["mode"])
                for r in csv.DictReader(fh)]
    dur = sc.duration_s
    held = [r for r in rows if r[0] > dur and r[4] == "HOLD"]
    assert held and held[-1][0] - held[0][0] > 5.0  # the autopilot's hold flew for a while after the hand-over
    assert min(r[1] for r in rows) > 0.0 and not res.summary["vehicle"]["collided"]
    assert math.hypot(held[-1][2] - park["x_m"], held[-1][3] - park["y_m"]) < 0.3  # held at the park point
