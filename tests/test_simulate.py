"""Scenarios (a), (b), (c) flown in-process: the paper's results, with both QP backends, and the
``companion simulate`` command (files, summary keys, exit codes)."""

import csv
import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from companion.lab import simulate as simulate_cli
from companion.config.controller import load_controller_config
from companion.config.scenario import load_scenario
from companion.exit_codes import ExitCode
from companion.lab.simulate import run_scenario, settle_time_s

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios"
CFG = load_controller_config(ROOT / "config" / "controller.yaml")
REQUIRED_KEYS = {
    "scenario", "cbf", "steps", "min_clearance_m", "collided", "infeasible_steps", "fallback_steps",
    "max_cbf_residual", "final_error_m", "settle_time_s", "min_thrust_n", "max_thrust_n", "max_abs_moment_nm",
    "step_time_us_median", "step_time_us_p99",
}


def _check_safe_run(s, trace):
    assert set(REQUIRED_KEYS) <= set(s)
    assert s["cbf"] is True
    assert s["min_clearance_m"] > 0.0 and not s["collided"]
    assert s["infeasible_steps"] == 0 and s["fallback_steps"] == 0
    assert s["max_cbf_residual"] <= 1e-9
    assert 0.0 <= s["min_thrust_n"] and s["max_thrust_n"] <= CFG.model.max_thrust_n
    assert s["max_abs_moment_nm"] <= CFG.model.max_moment_nm
    # the summary's clearance is the physics grid's: recompute it from the trace independently
    clear = np.min([np.hypot(trace.state[:, 0] - c[:, 0], trace.state[:, 1] - c[:, 1]) - o.radius_m
                    for o, c in zip(load_scenario(SCEN / f"{s['scenario']}.yaml").obstacles,
                                    trace.obstacle_centers_m.values())], axis=0)
    assert np.min(clear) == pytest.approx(s["min_clearance_m"], abs=1e-12)
    assert len(trace.t_s) == s["steps"] * int(s["physics_rate_hz"] / s["control_rate_hz"]) + 1
    assert all(v > 0 for v in s["min_h_by_obstacle"].values())  # on the physics grid, between control instants too
    assert all(v >= 0 for v in s["min_g_hat_by_obstacle"].values())
    json.dumps(s, allow_nan=False)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
@pytest.mark.parametrize("name", ["a", "b", "c"])
def test_scenarios_are_safe_with_the_cbf(name, backend):
    res = run_scenario(load_scenario(SCEN / f"{name}.yaml"), CFG, cbf_enabled=True, backend=backend)
    s = res.summary
    assert s["backend"] == backend
    _check_safe_run(s, res.trace)
    if name == "a":
        # reaches and holds the goal (6, 6) within 5 cm, in under 10 s
        assert s["settle_time_s"] is not None and s["settle_time_s"] < 10.0
        assert s["final_error_m"] < 0.05
    else:
        assert s["settle_time_s"] is None  # a moving reference has no settling time
        assert s["final_error_m"] < 0.05  # tracking again once past the obstacles


def test_scenario_a_without_the_cbf_enters_the_obstacle():
    s = run_scenario(load_scenario(SCEN / "a.yaml"), CFG, cbf_enabled=False).summary
    assert s["cbf"] is False
    assert s["min_clearance_m"] < 0.0 and s["collided"]
    assert s["infeasible_steps"] == 0 and s["max_cbf_residual"] == 0.0


def test_a_scenario_without_obstacles_flies_and_reports(tmp_path):
    text = (SCEN / "a.yaml").read_text()
    text = text[: text.index("obstacles:")] + "obstacles: []\nworld:\n  ground_y_m: -10.0\n"
    p = tmp_path / "empty.yaml"
    p.write_text(text)
    sc = load_scenario(p)
    s = run_scenario(sc, CFG).summary
    assert s["min_clearance_m"] is None and s["collided"] is False and s["max_cbf_residual"] == 0.0
    assert s["final_error_m"] < 0.05
    json.dumps(s, allow_nan=False)  # valid JSON: no NaN or infinity in the summary


def test_settle_time_definition():
    t = np.arange(6) * 1.0
    assert settle_time_s(t, np.array([1, 0.01, 0.2, 0.04, 0.03, 0.01])) == 3.0
    assert settle_time_s(t, np.array([1, 0.01, 0.01, 0.01, 0.01, 0.2])) is None
    assert settle_time_s(t, np.full(6, 0.01)) == 0.0


@pytest.mark.timeout(120)
def test_cli_writes_steps_summary_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    rc = simulate_cli.main(["--scenario", str(SCEN / "a.yaml"), "--out", str(out)])
    assert rc == ExitCode.OK
    s = json.loads((out / "summary.json").read_text())
    assert REQUIRED_KEYS <= set(s) and s["scenario"] == "a" and s["cbf"] is True
    with (out / "steps.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == s["steps"] == 3000
    assert {"t_s", "thrust_n", "moment_nm", "status", "h_disk", "g_hat_disk", "max_cbf_residual"} <= set(rows[0])
    assert float(rows[1]["t_s"]) == pytest.approx(1 / CFG.rate_hz)
    assert max(float(r["max_cbf_residual"]) for r in rows) == pytest.approx(s["max_cbf_residual"])
    for png in ("path.png", "inputs.png", "errors.png", "clearance.png"):
        data = (out / "plots" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    table = capsys.readouterr().out  # the human table (companion/cli/report.py); the record is summary.json
    assert "min clearance" in table and f"{s['min_clearance_m']:.4g} m" in table
    assert not list(out.glob("*.png"))  # plots in OUT/plots/ only, as every command


def test_cli_reports_config_errors_with_exit_code_3(tmp_path, capsys):
    bad = tmp_path / "controller.yaml"
    bad.write_text((ROOT / "config" / "controller.yaml").read_text().replace("eta1: 2.0", "eta1: 9.0"))
    rc = simulate_cli.main(["--scenario", str(SCEN / "a.yaml"), "--out", str(tmp_path / "o"),
                          "--controller-config", str(bad)])
    assert rc == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert str(bad) in err and "position.eta1" in err and "9.0" in err
    rc = simulate_cli.main(["--scenario", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")])
    assert rc == ExitCode.CONFIG
    assert "file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_cli_refuses_a_start_inside_the_barrier(tmp_path, capsys):
    sc = (SCEN / "a.yaml").read_text().replace("center_m: [3.0, 3.0]", "center_m: [1.6, 0.0]")
    p = tmp_path / "a_close.yaml"
    p.write_text(sc)  # start 1.6 m from a 1.5 m disk with β = 1.5: ĝ(0) < 0
    rc = simulate_cli.main(["--scenario", str(p), "--out", str(tmp_path / "o")])
    assert rc == ExitCode.CONFIG
    assert "'disk'" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_companion_simulate_as_a_process_no_cbf(tmp_path):
    out = tmp_path / "nocbf"
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "simulate", "--scenario", str(SCEN / "a.yaml"), "--out", str(out),
         "--no-cbf", "--no-plots"], cwd=ROOT, capture_output=True, text=True, timeout=110,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["cbf"] is False and s["min_clearance_m"] < 0
    assert math.isfinite(s["step_time_us_median"]) and s["step_time_us_p99"] >= s["step_time_us_median"]
