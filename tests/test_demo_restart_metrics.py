"""After a restart (``companion impair``'s restart level, ``DemoOptions.restart_at_s``) the tracking figures
are those of the mission that was flown to its end, the new companion's, on the truth: its own t = 0 is its
summary's mission_start_time_boot_ms, not the vehicle's first OFFBOARD entry (truth t_s = 0)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from companion.config import load_scenario
from companion.lab import demo

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios" / "a.yaml"  # setpoint (6, 6), duration 12 s


def _truth(first_ms: float, t_goal_s: float) -> dict:
    """A synthetic truth log at 1 kHz (t_s from the vehicle's first OFFBOARD entry at ``first_ms``): 1 m short
    of the goal in x until t_s = ``t_goal_s``, on the goal from then on."""
    t = np.arange(-1000, 25001) / 1000.0
    x = np.where(t < t_goal_s, 5.0, 6.0)
    return {"t_s": t, "time_boot_ms": first_ms + 1000.0 * t, "x_m": x, "y_m": np.full_like(t, 6.0)}


def _merge(tmp_path, truth, restart, t0_ms):
    sc = load_scenario(SCEN)
    opts = demo.DemoOptions(scenario_path=SCEN, out_dir=tmp_path, plots=False)
    comp = {"mission_start_time_boot_ms": t0_ms, "final_error_m": 123.0}  # the companion's own (estimate)
    summary, _ = demo._merge(opts, sc, comp, {"min_clearance_m": 1.0, "collided": False}, truth, 1.0, 0, restart,
                             None, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["final_error_m"] == summary["final_error_m"]
    return summary


def test_after_a_restart_the_final_error_is_the_new_missions_on_the_truth(tmp_path):
    # the vehicle entered OFFBOARD at 10 000 ms; the new companion's mission started at 15 000 ms (t_s = 5 s) and
    # ended at t_s = 17 s; the vehicle reached the goal at t_s = 16.5 s
    truth = _truth(10_000.0, 16.5)
    s = _merge(tmp_path, truth, {"killed_after_mission_start_s": 2.0}, 15_000)
    assert s["final_error_m"] == 0.0  # at the new mission's t = 12 s (t_s = 17 s), not at t_s = 12 s (1 m)
    assert math.isclose(s["settle_time_s"], 11.5)  # on the new mission's clock
    assert s["truth_metrics_mission"] == {"companion": "restarted", "mission_start_time_boot_ms": 15_000}


def test_without_a_restart_the_vehicles_mission_clock_is_kept(tmp_path):
    truth = _truth(10_000.0, 11.0)
    s = _merge(tmp_path, truth, None, 10_000)
    assert s["final_error_m"] == 0.0 and math.isclose(s["settle_time_s"], 11.0)
    assert "truth_metrics_mission" not in s
    s = _merge(tmp_path, _truth(10_000.0, 12.5), None, 10_000)
    assert s["final_error_m"] == 1.0  # the same log cut at t_s = 12 s, 1 m short
