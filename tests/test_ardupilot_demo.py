"""Issue 15: the README's demo command with the ArduPilot personality, as a user types it (a real process):
the companion reads MOT_THST_EXPO / MOT_THST_HOVER / ATC_ANGLE_BOOST, finds its thrust map consistent and reaches
the goal on the vehicle's ground truth; a thrust map that does not fit is refused before arming, naming both
values."""

from __future__ import annotations

import json
import pathlib

import pytest
from demos import ardupilot_demo

ROOT = pathlib.Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.integration]


_demo = ardupilot_demo


@pytest.mark.xdist_group("ardupilot_readme")  # tests/conftest.py's ardupilot_readme flight, on one worker
@pytest.mark.timeout(450)
def test_readme_demo_with_the_ardupilot_personality_reaches_its_goal(ardupilot_readme):
    tmp_path, r = ardupilot_readme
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


@pytest.mark.xdist_group("ardupilot_readme")  # tests/conftest.py's ardupilot_readme flight, on one worker
@pytest.mark.timeout(450)
def test_guid_timeout_the_personality_publishes_is_set_short_and_confirmed(ardupilot_readme):
    """The personality publishes ArduPilot's default GUID_TIMEOUT (3 s): the companion sets it to
    autopilot.ardupilot.set_guid_timeout_s (0.3 s) with PARAM_SET, confirmed by PARAM_VALUE, before arming."""
    tmp_path, r = ardupilot_readme
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    comp = json.loads((tmp_path / "run" / "companion" / "summary.json").read_text())
    assert comp["autopilot_params"]["GUID_TIMEOUT"] == pytest.approx(0.3)
    assert comp["autopilot_params"]["GUID_TIMEOUT_before"] == pytest.approx(3.0)
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "GUID_TIMEOUT = 3 s, longer than autopilot.ardupilot.max_guid_timeout_s = 0.5 s" in log
    assert log.index("-> PARAM_SET GUID_TIMEOUT = 0.3") < log.index("-> arming")
    vlog = (tmp_path / "run" / "vehicle.log").read_text()
    assert "PARAM_SET GUID_TIMEOUT = 0.3" in vlog  # the vehicle took it


@pytest.mark.timeout(450)
def test_a_long_guid_timeout_is_refused_before_arming_when_the_companion_may_not_set_it(tmp_path):
    r = _demo(tmp_path / "run", "--set", "autopilot.ardupilot.set_guid_timeout_s=0")
    assert r.returncode != 0
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "ArduPilot: GUID_TIMEOUT = 3 s, longer than autopilot.ardupilot.max_guid_timeout_s = 0.5 s" in log
    assert "param set GUID_TIMEOUT 0.3" in log and "(exit 5 REFUSED)" in log
    assert "-> arming" not in log and "-> PARAM_SET" not in log


@pytest.mark.timeout(450)
def test_a_short_guid_timeout_is_only_read(tmp_path):
    r = _demo(tmp_path / "run", "--set-vehicle", "autopilot.ardupilot_guid_timeout_s=0.4")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    comp = json.loads((tmp_path / "run" / "companion" / "summary.json").read_text())
    assert comp["autopilot_params"] == {"GUID_OPTIONS": 8.0, "GUID_TIMEOUT": pytest.approx(0.4)}
    assert "-> PARAM_SET" not in (tmp_path / "run" / "companion.log").read_text()
