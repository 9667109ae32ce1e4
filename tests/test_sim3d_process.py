"""The 3D vehicle as a real process in lockstep: determinism by seed, and telemetry against the truth
through the plane ↔ NED mapping (heading, offset, initial roll / yaw / lateral errors, lateral wind)."""

import csv
import json
import math

import pytest

from sim_vehicle.testing import free_udp_port, run_trivial_client, start_vehicle

pytestmark = pytest.mark.integration

CONFIG = """vehicle: {dynamics: 3d}
plane: {heading_rad: 0.3, offset_m: 1.0}
dynamics_3d: {initial_roll_rad: 0.1, initial_yaw_error_rad: -0.05, initial_lateral_m: 0.2, lateral_wind_n: 0.3,
              gust: {force_n: 1.0, start_s: 0.5, duration_s: 0.5}}
"""


def _level_a(tmp_path):
    """Scenario (a) starting level: it starts on its side (pitch +90°), where ZYX roll and yaw are degenerate
    (only their difference is defined) and the initial roll and yaw errors could not be told apart."""
    text = open("config/scenarios/a.yaml").read()
    old = "theta_rad: -1.5707963267948966,"
    assert old in text
    p = tmp_path / "a_level.yaml"
    p.write_text(text.replace(old, "theta_rad: 0.0,"))
    return p


def _fly(tmp_path, name, *extra, **client):
    cfg = tmp_path / "vehicle_3d_test.yaml"
    cfg.write_text(CONFIG)
    out = tmp_path / name
    port = free_udp_port()
    proc = start_vehicle(_level_a(tmp_path), f"udpout:127.0.0.1:{port}", out, "--config", str(cfg),
                         "--lockstep", *extra)
    try:
        res = run_trivial_client(port, **client)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return out, res, code


def _rows(out):
    with open(out / "truth.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.timeout(90)
def test_3d_lockstep_same_seed_gives_identical_truth_logs(tmp_path):
    runs = [_fly(tmp_path, f"run{i}", "--seed", str(seed), "--duration", "2") for i, seed in enumerate((7, 7, 8))]
    for out, _, code in runs:
        assert code == 0
        s = json.loads((out / "truth_summary.json").read_text())
        assert s["dynamics"] == "3d" and s["lockstep_timeouts"] == 0 and s["duration_s"] == pytest.approx(2.0)
        assert s["max_abs_lateral_m"] > 0.2  # the wind and the gust pushed it off the plane (no one holds it)
    a, b, c = ((r[0] / "truth.csv").read_bytes() for r in runs)
    assert len(a.splitlines()) == 2001 + 1
    assert a == b and a != c


@pytest.mark.timeout(60)
def test_3d_telemetry_matches_truth_through_the_plane_mapping(tmp_path):
    out, res, code = _fly(tmp_path, "frames", "--duration", "1.5", record=True)
    assert code == 0
    truth = {r["time_boot_ms"]: r for r in _rows(out)}
    n = 0
    for typ, ms, m in res.samples:
        r = truth.get(str(ms))
        if r is None:
            continue
        n += 1
        if typ == "LOCAL_POSITION_NED":
            assert m.x == pytest.approx(float(r["north_m"]), abs=0.06)  # 1σ = 0.01 m per axis
            assert m.y == pytest.approx(float(r["east_m"]), abs=0.06)
            assert m.z == pytest.approx(float(r["down_m"]), abs=0.06)
            # and the in-plane columns are the projection: x along u = (cos 0.3, sin 0.3), y = −down
            x = float(r["north_m"]) * math.cos(0.3) + float(r["east_m"]) * math.sin(0.3)
            assert float(r["x_m"]) == pytest.approx(x, abs=1e-6)
            lat = -float(r["north_m"]) * math.sin(0.3) + float(r["east_m"]) * math.cos(0.3) - 1.0
            assert float(r["lateral_m"]) == pytest.approx(lat, abs=1e-6)
        else:
            assert m.roll == pytest.approx(float(r["roll_rad"]), abs=0.03)  # 1σ = 0.005 rad
            assert m.pitch == pytest.approx(float(r["pitch_rad"]), abs=0.03)
            assert m.yaw == pytest.approx(float(r["yaw_rad"]), abs=0.03)
            assert -m.pitchspeed == pytest.approx(float(r["theta_rate_rad_s"]), abs=0.12)
    assert n > 600
    first = _rows(out)[0]
    assert float(first["roll_rad"]) == pytest.approx(0.1, abs=1e-6)
    assert float(first["heading_error_rad"]) == pytest.approx(-0.05, abs=1e-6)
    assert float(first["lateral_m"]) == pytest.approx(0.2, abs=1e-6)
