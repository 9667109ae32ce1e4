"""sim_vehicle's configuration and scenario reader, and the CLI's exit codes for bad input."""

import math

import pytest

from sim_vehicle.cli import main, parse_injections
from sim_vehicle.config import load_scenario_world, load_vehicle_config
from sim_vehicle.errors import VehicleConfigError


def test_reads_the_shipped_scenarios():
    a = load_scenario_world("config/scenarios/a.yaml")
    assert a.initial_state == pytest.approx((0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0))
    assert [(o.id, o.center_m, o.radius_m) for o in a.obstacles] == [("disk", (3.0, 3.0), 1.5)]
    assert a.ground_y_m == -10.0
    b = load_scenario_world("config/scenarios/b.yaml")
    assert b.initial_state[3] == 2.0 and len(b.obstacles) == 3
    c = load_scenario_world("config/scenarios/c.yaml")
    (m,) = c.obstacles
    assert m.kind == "moving" and m.mavlink_sysid == 101
    # centre 2.5 (cos(0.5 t + π), sin(0.5 t + π))
    for t in (0.0, 1.0, 7.0):
        assert m.motion_x.position(t) == pytest.approx(2.5 * math.cos(0.5 * t + math.pi))
        assert m.motion_y.position(t) == pytest.approx(2.5 * math.sin(0.5 * t + math.pi))
        h = 1e-6
        assert m.motion_x.velocity(t) == pytest.approx(
            (m.motion_x.position(t + h) - m.motion_x.position(t - h)) / (2 * h), abs=1e-6)


def _write(tmp_path, text, name="v.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, key, value",
    [
        ("vehicle: {mass_kg: -1.0}\n", "vehicle.mass_kg", "-1.0"),
        ("vehicle: {mass_kg: fast}\n", "vehicle.mass_kg", "'fast'"),
        ("vehicle: {mas_kg: 1.0}\n", "vehicle.mas_kg", "1.0"),
        ("timing: {physics_rate_hz: 1100}\n", "timing.physics_rate_hz", "1100"),
        ("sensors: {position_rate_hz: 100}\n", "sensors.position_rate_hz", "100"),
        ("autopilot: {offboard_loss_timeout_s: .nan}\n", "autopilot.offboard_loss_timeout_s", "nan"),
        ("wind: {force_n: [1.0]}\n", "wind.force_n", "[1.0]"),
        ("security: {link_id: 300}\n", "security.link_id", "300"),
        ("security: {signing_key_file: no/such.key}\n", "security.signing_key_file", "'no/such.key'"),
        ("security: {require_signing: true}\n", "security.require_signing", "True"),
    ],
)
def test_bad_vehicle_config_exits_3_with_one_line(tmp_path, capsys, text, key, value):
    cfg = _write(tmp_path, text)
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle_config(cfg)
    assert e.value.key == key
    code = main(["--scenario", "config/scenarios/a.yaml", "--connect", "udpout:127.0.0.1:9", "--out",
                 str(tmp_path / "out"), "--config", str(cfg)])
    assert code == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(cfg) in err and key in err and value in err


def test_out_of_range_error_names_the_allowed_range(tmp_path):
    with pytest.raises(VehicleConfigError) as e:
        load_vehicle_config(_write(tmp_path, "mismatch: {mass_scale: 20}\n"))
    assert "allowed: [0.1, 10.0]" in str(e.value)


def test_bad_scenario_exits_3(tmp_path, capsys):
    text = (tmp_path / "s.yaml")
    text.write_text(open("config/scenarios/a.yaml").read().replace("radius_m: 1.5", "radius_m: -1.5"))
    code = main(["--scenario", str(text), "--connect", "udpout:127.0.0.1:9", "--out", str(tmp_path / "o")])
    assert code == 3
    err = capsys.readouterr().err
    assert "obstacles[0].radius_m" in err and "-1.5" in err


def test_missing_scenario_file_exits_3(tmp_path, capsys):
    assert main(["--scenario", str(tmp_path / "nope.yaml"), "--connect", "udpout:127.0.0.1:9", "--out",
                 str(tmp_path)]) == 3
    assert "file not found" in capsys.readouterr().err


def test_usage_errors_exit_2(tmp_path, capsys):
    base = ["--scenario", "config/scenarios/a.yaml", "--connect", "udpout:127.0.0.1:9", "--out", str(tmp_path)]
    assert main(base + ["--realtime", "--lockstep"]) == 2
    assert main(base + ["--inject", "explode"]) == 2
    assert "refuse_arm" in capsys.readouterr().err  # lists the allowed faults
    assert main(base + ["--inject", "silence_after_s=soon"]) == 2
    assert main(base + ["--speedup", "-3"]) == 2
    assert main(base + ["--no-such-option"]) == 2  # (no argument is required: the defaults meet companion fly's)


def test_parse_injections():
    inj = parse_injections(["refuse_arm", "mute_position", "silence_after_s=2.5"])
    assert inj.refuse_arm and inj.mute_position and not inj.refuse_mode and inj.silence_after_s == 2.5
