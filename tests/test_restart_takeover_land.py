"""A companion restarted mid-flight that starts slowly takes the vehicle over from AUTO.LAND and flies it to
the goal; the demo's final error is that of the new companion's mission, on the truth (docs/robustness.md, the
take-over from AUTO.LAND: the 0.28 m once reported was the error at the first mission's t = 12 s)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import load_scenario
from companion.lab.demo import DemoOptions, run_demo

ROOT = Path(__file__).resolve().parents[1]
SCEN_A = ROOT / "config" / "scenarios" / "a.yaml"
SLOW_START_S = 5.0  # added to the new companion's start-up: the vehicle (hold 3 s after the kill) is landing


class _SlowRestart:
    """``spawn`` hook: the second ``companion fly`` starts SLOW_START_S late (in its own process, then exec)."""

    def __init__(self):
        self.flies = 0

    def __call__(self, cmd, **kw):
        if "fly" in cmd and any("companion.cli" in c for c in cmd):
            self.flies += 1
            if self.flies == 2:
                cmd = [sys.executable, "-c",
                       f"import os, sys, time; time.sleep({SLOW_START_S}); os.execv(sys.argv[1], sys.argv[1:])", *cmd]
        return subprocess.Popen(cmd, **kw)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_slow_restart_takes_over_from_auto_land_and_its_final_error_is_its_own(tmp_path):
    sc = load_scenario(SCEN_A)
    out = tmp_path / "restart"
    spawn = _SlowRestart()
    res = run_demo(DemoOptions(scenario_path=SCEN_A, out_dir=out, realtime=True, seed=4, timeout_s=150,
                               restart_at_s=2.0, linger_s=1.0, plots=False, spawn=spawn), sc)
    s = res.summary
    assert spawn.flies == 2 and s["took_over_armed_vehicle"] is True and s["exit_code"] == 0
    with open(out / "vehicle" / "truth.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["t_s"]) >= 0.0]
    modes = [r["mode"] for r in rows]
    back = next(i for i in range(1, len(modes)) if modes[i] == "OFFBOARD" and modes[i - 1] != "OFFBOARD")
    assert modes[back - 1] == "LAND"  # taken over while the autopilot was landing it
    assert all(r["armed"] == "1" for r in rows)
    t0_ms = json.loads((out / "companion-restart" / "summary.json").read_text())["mission_start_time_boot_ms"]
    assert s["truth_metrics_mission"] == {"companion": "restarted", "mission_start_time_boot_ms": t0_ms}
    # the truth when the new mission ended (its t = 12 s; the vehicle stays in OFFBOARD until then)
    end = [r for r in rows if float(r["time_boot_ms"]) <= t0_ms + 1000.0 * sc.duration_s + 1e-6][-1]
    goal = (sc.reference.x_m, sc.reference.y_m)
    err_end = math.hypot(float(end["x_m"]) - goal[0], float(end["y_m"]) - goal[1])
    assert err_end < 0.05 and s["final_error_m"] == pytest.approx(err_end, abs=1e-9)
    # the first mission's t = 12 s fell early in the new mission, far from the goal: the figure once reported
    at12 = [r for r in rows if float(r["t_s"]) <= sc.duration_s + 1e-9][-1]
    assert math.hypot(float(at12["x_m"]) - goal[0], float(at12["y_m"]) - goal[1]) > 0.1
