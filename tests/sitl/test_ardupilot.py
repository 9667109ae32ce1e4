"""Opt-in: the companion against real ArduCopter SITL (docs/sitl-ardupilot.md). Skipped unless
ARDUPILOT_SITL_BUILD points at an ArduPilot SITL build (the arducopter binary, build/sitl or the tree) and the
machine lets us make a network namespace (root, `ip`). Every figure is SITL's own ground truth (SIM_STATE),
recorded by tests/sitl/ardupilot.py, never the companion's estimate."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
pytestmark = [pytest.mark.sitl, pytest.mark.integration, pytest.mark.slow]


def _build() -> str:
    b = os.environ.get("ARDUPILOT_SITL_BUILD")
    if not b:
        pytest.skip("ARDUPILOT_SITL_BUILD is not set (opt-in ArduCopter SITL tests)")
    sys.path.insert(0, str(HERE))
    from ardupilot import resolve_build  # noqa: E402  (tests/sitl is not a package)

    try:
        resolve_build(b)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 for a loopback-only network namespace")
    return b


def _fly(tmp_path: Path, *args: str) -> dict:
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, str(HERE / "ardupilot.py"), "--ap", _build(), "--run", str(run), *args],
                       timeout=900)
    res = json.loads((run / "result.json").read_text())
    res["_harness_exit"] = r.returncode
    return res


@pytest.mark.timeout(960)
def test_a_sitl_direct_tcp_is_safe_on_sitl_truth(tmp_path):
    res = _fly(tmp_path)
    assert "harness_error" not in res, res
    assert res["companion_exit"] == 0, res.get("companion")
    assert res["mission_span_s"] > 11.0 and res["truth_rows"] > 500  # the whole mission on truth (50 Hz)
    assert res["min_clearance_m"] > 0.0
    assert res["max_abs_lateral_m"] < 0.3
    assert res["final_error_m"] < 0.10
    assert res["mode_at_end"] == 5 and res["armed_at_end"]  # handed over to LOITER, still flying


@pytest.mark.timeout(960)
def test_a_sitl_through_mavproxy(tmp_path):
    res = _fly(tmp_path, "--mavproxy", "--rate-hz", "50")  # 50 Hz through MAVProxy (docs, section 4)
    assert "harness_error" not in res, res
    assert res["companion_exit"] == 0, res.get("companion")
    assert res["min_clearance_m"] > 0.0 and res["max_abs_lateral_m"] < 0.3 and res["final_error_m"] < 0.10


@pytest.mark.timeout(600)
def test_guid_options_unset_is_refused_before_arming(tmp_path):
    res = _fly(tmp_path, "--guid-options", "0", "--no-takeoff", "--after-s", "2")
    assert "harness_error" not in res, res
    assert res["companion_exit"] == 5
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "GUID_OPTIONS = 0: bit 3 (value 8) is not set" in log and "param set GUID_OPTIONS 8" in log
    assert "-> arming" not in log and not res["ever_armed"]  # the recorder's HEARTBEATs: never armed


@pytest.mark.timeout(960)
def test_stop_requested_mid_mission_hands_over_to_loiter(tmp_path):
    """SIGTERM 4 s into the mission: the companion switches to BRAKE, then (at rest) LOITER, both confirmed, and
    stops streaming, exit 143;
    on truth the vehicle then holds near where it was (RC throttle centred by the harness)."""
    res = _fly(tmp_path, "--interrupt", "term", "--interrupt-at-s", "4", "--after-s", "10")
    assert "harness_error" not in res, res
    assert res["companion_exit"] == 143  # companion fly: 128 + SIGTERM after a clean hand-over
    log = (tmp_path / "run" / "companion.log").read_text()
    assert "stop requested (SIGINT/SIGTERM): switched to hold (LOITER) after BRAKE" in log
    assert log.index("vehicle: BRAKE, armed") < log.index("vehicle: LOITER, armed", log.index("-> switch to BRAKE"))
    assert res["mode_at_end"] == 5 and res["armed_at_end"]
    _held_after_interrupt(tmp_path / "run", res)


def _held_after_interrupt(run: Path, res: dict) -> None:
    """On truth, from the interrupt on: still flying well above the ground, and at rest within 3.5 m of where it
    was handed over (LOITER stops a moving vehicle over a few metres: docs, section 5)."""
    t_int, p = res["interrupted_at_truth"]["time_boot_ms"], res["interrupted_at_truth"]
    with (run / "truth.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["time_boot_ms"]) > t_int]
    assert rows and (int(rows[-1]["time_boot_ms"]) - t_int) / 1000.0 > 8.0
    assert min(float(r["up_m"]) for r in rows) > 1.0
    dist = [((float(r["north_m"]) - p["north_m"]) ** 2 + (float(r["up_m"]) - p["up_m"]) ** 2) ** 0.5 for r in rows]
    assert max(dist) < 3.5
    last = rows[-1]
    assert (float(last["vn_m_s"]) ** 2 + float(last["vd_m_s"]) ** 2) ** 0.5 < 0.2 and last["mode"] == "5"


@pytest.mark.timeout(960)
def test_a_frozen_companion_leaves_guided_levelled_after_guid_timeout(tmp_path):
    """SIGSTOP 4 s into the mission (no setpoint, no mode change from us): ArduPilot stays in GUIDED and, after
    GUID_TIMEOUT (here 0.3 s), levels and holds its altitude (mode_guided.cpp angle_control_run); truth says it did
    not fall."""
    # with ArduPilot's default GUID_TIMEOUT of 3 s the last rates were flown into the ground (docs, section 5): the
    # harness leaves the default, the companion sets 0.3 s at start-up (autopilot.ardupilot.set_guid_timeout_s)
    res = _fly(tmp_path, "--interrupt", "stop", "--interrupt-at-s", "4", "--after-s", "10")
    assert "harness_error" not in res, res
    # (the companion is killed frozen: no summary; its log has the start-up)
    assert "GUID_TIMEOUT = 3 s, longer than" in (tmp_path / "run" / "companion.log").read_text()
    assert "set to 0.3 s" in (tmp_path / "run" / "companion.log").read_text()
    assert res["mode_while_frozen"] == 4 and res["armed_at_end"]
    t_int = res["interrupted_at_truth"]["time_boot_ms"]
    up_int = res["interrupted_at_truth"]["up_m"]
    with (tmp_path / "run" / "truth.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["time_boot_ms"]) > t_int]
    assert rows and (int(rows[-1]["time_boot_ms"]) - t_int) / 1000.0 > 8.0
    assert min(float(r["up_m"]) for r in rows) > up_int - 1.0  # altitude held (climb rate 0), no fall
    levelled = [r for r in rows if int(r["time_boot_ms"]) > t_int + 5000]
    assert max(abs(float(r["pitch_rad"])) + abs(float(r["roll_rad"])) for r in levelled) < 0.05


@pytest.mark.timeout(960)
@pytest.mark.parametrize("scenario", ["b_sitl", "c_sitl"])
def test_lifted_scenarios_are_safe_on_sitl_truth(tmp_path, scenario):
    """The PX4 issue's lifted (b) (three static disks) and (c) (a disk circling, streamed by the harness as
    sysid 101 through ArduPilot's routing): flown to the end, clear of every disk and the ground on truth (c: the
    disk where it was streamed at each truth row's vehicle time), in the plane."""
    res = _fly(tmp_path, "--scenario", str(HERE.parents[1] / "config" / "scenarios" / f"{scenario}.yaml"))
    assert "harness_error" not in res and "analysis_error" not in res, res
    assert res["companion_exit"] == 0, res.get("companion")
    assert res["mission_span_s"] > 24.0  # the whole 25 s mission on truth
    assert res["min_clearance_m"] > 0.0 and res["max_abs_lateral_m"] < 0.3
    assert res["mode_at_end"] == 5 and res["armed_at_end"]
