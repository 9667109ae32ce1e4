"""Issue 15: the README's demo command with the ArduPilot personality, as a user types it (a real process):
the companion reads MOT_THST_EXPO / MOT_THST_HOVER / ATC_ANGLE_BOOST, finds its thrust map consistent and reaches
the goal on the vehicle's ground truth; a thrust map that does not fit is refused before arming, naming both
values."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration]


def _demo(out: pathlib.Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "companion", "demo", "--vehicle-config", "config/vehicle_ardupilot.yaml",
                           "--tcp", "--out", str(out), *extra], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=400, start_new_session=True)


@pytest.mark.timeout(450)
def test_readme_demo_with_the_ardupilot_personality_reaches_its_goal(tmp_path):
    r = _demo(tmp_path / "run")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["vehicle"]["autopilot"] == "ardupilot"
    assert s["final_error_m"] < 0.01  # ground truth (vehicle truth log), was 0.86 m before the check
    assert s["min_clearance_m"] > 0.5
    comp = json.loads((tmp_path / "run" / "companion" / "summary.json").read_text())
    assert comp["thrust_map"]["autopilot_params"] == {"MOT_THST_EXPO": pytest.approx(0.3),
                                                      "MOT_THST_HOVER": pytest.approx(9.81 / 40.0),
                                                      "ATC_ANGLE_BOOST": 0.0}
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "thrust map consistent: MOT_THST_EXPO = 0.3, curve_factor 0" in log


@pytest.mark.timeout(450)
def test_a_curve_the_autopilot_already_linearises_is_refused_before_arming(tmp_path):
    r = _demo(tmp_path / "run", "--config", "config/companion_3d.yaml")
    assert r.returncode != 0
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "thrust_map.curve_factor = 0.3 but the autopilot linearises its thrust with MOT_THST_EXPO = 0.3" in log
    assert "(exit 3 CONFIG)" in log and "-> arming" not in log
