"""Scenarios flown against real PX4 SIH, judged on SIH's ground truth (tests/sitl/px4_sih.py).

The thresholds are the issue's acceptance figures: exit 0; on the truth min clearance > 0, max |lateral| < 0.3 m,
final error < 0.1 m (setpoint scenario). Real time against a real autopilot: one flight each (the repeated
measurements are in docs/sitl-px4.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from px4_sih import ROOT, FlightOptions, fly_once

SCEN = ROOT / "config" / "scenarios"


@pytest.mark.timeout(420)
def test_a_sitl_on_px4_sih(px4_build, tmp_path):
    r = fly_once(FlightOptions(px4_build, SCEN / "a_sitl.yaml"), tmp_path / "a")
    assert r.exit_code == 0, (r.note, r.companion_summary.get("exit_reason"))
    assert r.truth_samples > 500
    assert r.min_clearance_m is not None and r.min_clearance_m > 0.0
    assert r.max_abs_lateral_m < 0.3
    assert r.final_error_m < 0.1
    assert r.hover_updates and r.hover_updates > 0


@pytest.mark.timeout(420)
@pytest.mark.parametrize("name", ["b_sitl", "c_sitl"])
def test_tracking_scenarios_on_px4_sih(px4_build, tmp_path, name):
    r = fly_once(FlightOptions(px4_build, SCEN / f"{name}.yaml"), tmp_path / name)
    assert r.exit_code == 0, (r.note, r.companion_summary.get("exit_reason"))
    assert r.min_clearance_m is not None and r.min_clearance_m > 0.0


@pytest.mark.timeout(480)
def test_a_sitl_on_px4_sih_with_external_vision(px4_build, tmp_path):
    """The indoor configuration (docs/sitl-px4.md, "External vision"): PX4's EKF2 on a motion-capture stand-in
    (the truth plus 5 mm of noise) instead of GNSS; the same thresholds, judged on the same truth."""
    r = fly_once(FlightOptions(px4_build, SCEN / "a_sitl.yaml", ev=True), tmp_path / "a-ev")
    assert r.exit_code == 0, (r.note, r.companion_summary.get("exit_reason"))
    assert r.min_clearance_m is not None and r.min_clearance_m > 0.0
    assert r.max_abs_lateral_m < 0.3
    assert r.final_error_m < 0.1
