"""config/companion.yaml: the shipped file loads; every error names file, key, value and range."""

from pathlib import Path

import pytest
import yaml

from companion.cli import fly as fly_cli
from companion.config.companion import load_companion_config
from companion.config.errors import ConfigError
from companion.exit_codes import ExitCode

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config" / "companion.yaml"


def _write(tmp_path, mutate) -> Path:
    data = yaml.safe_load(SHIPPED.read_text())
    mutate(data)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_shipped_config_loads_with_the_contract_defaults():
    c = load_companion_config(SHIPPED)
    assert (c.link.source_component, c.link.target_system, c.link.target_component) == (191, 1, 1)
    assert c.rate_hz == 250.0 and c.tau_s == 0.02
    assert c.thrust_map.kind == "max_thrust" and c.thrust_map.scale_per_n(1.0, 9.81) == pytest.approx(1 / 40)
    assert c.session.end_action in ("hold", "land") and c.session.stream_before_offboard_s >= 1.0
    # The estimator is tuned for the bundled vehicle's default noise (docs/interfaces.md).
    e = c.estimator
    assert (e.position_sigma_m, e.velocity_sigma_m_s, e.angle_sigma_rad, e.angle_rate_sigma_rad_s) == (
        0.01, 0.02, 0.005, 0.02)


def test_hover_thrust_map():
    c = load_companion_config(SHIPPED)
    from companion.config.companion import ThrustMap

    tm = ThrustMap("hover", 40.0, 0.4)
    assert tm.scale_per_n(1.5, 9.81) * 1.5 * 9.81 == pytest.approx(0.4)
    assert c.thrust_map.max_thrust_n == 40.0


@pytest.mark.parametrize(
    "mutate,key,fragment",
    [
        (lambda d: d["rate_loop"].update(tau_s=-0.02), "rate_loop.tau_s", "out of range"),
        (lambda d: d["session"].update(end_action="crash"), "session.end_action", "unknown choice"),
        (lambda d: d["session"].update(stream_before_offboard_s=0.5), "session.stream_before_offboard_s", "out of range"),
        (lambda d: d["link"].update(target_system=0), "link.target_system", "out of range"),
        (lambda d: d["link"].update(tagret_component=1), "link.tagret_component", "unknown key"),
        (lambda d: d["estimator"].update(position_sigma_m=float("nan")), "estimator.position_sigma_m", "finite"),
        (lambda d: d["thrust_map"].update(kind="newtons"), "thrust_map.kind", "unknown choice"),
        (lambda d: d["thrust_map"].update(hover_thrust=1.0), "thrust_map.hover_thrust", "out of range"),
        (lambda d: d["watchdog"].update(telemetry_stale_s=0.001), "watchdog.telemetry_stale_s", "one control period"),
        (lambda d: d["watchdog"].update(max_consecutive_infeasible=2.5), "watchdog.max_consecutive_infeasible", "integer"),
        (lambda d: d.pop("session"), "session", "missing"),
        (lambda d: d.update(extra={}), "extra", "unknown key"),
    ],
)
def test_errors_name_file_key_value_and_range(tmp_path, mutate, key, fragment):
    p = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as ei:
        load_companion_config(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg and fragment in msg, msg


def test_fly_cli_reports_a_config_error_with_exit_3(tmp_path, capsys):
    p = _write(tmp_path, lambda d: d["rate_loop"].update(tau_s=5.0))
    rc = fly_cli.main(["--scenario", str(ROOT / "config/scenarios/a.yaml"), "--out", str(tmp_path / "o"),
                       "--config", str(p)])
    assert rc == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "rate_loop.tau_s = 5.0" in err and "[0.0001, 1.0]" in err


def test_fly_cli_runs_at_the_companion_files_rate_whatever_the_controller_file_says(tmp_path, caplog):
    # one control-rate setting (issue 14): 500 Hz here, 250 Hz in the controller file (companion simulate's);
    # not a configuration error: fly goes on to wait for the vehicle (none here: exit 4)
    p = _write(tmp_path, lambda d: (d["control"].update(rate_hz=500.0),
                                    d["session"].update(heartbeat_timeout_s=0.5)))
    caplog.set_level("INFO")
    rc = fly_cli.main(["--scenario", str(ROOT / "config/scenarios/a.yaml"), "--out", str(tmp_path / "o"),
                       "--config", str(p), "--connect", "udpin:127.0.0.1:1"])
    assert rc == ExitCode.NO_HEARTBEAT
    assert any("control rate 500 Hz from" in r.getMessage() and "control.rate_hz = 250" in r.getMessage()
               for r in caplog.records)


def test_fly_cli_usage_error_is_exit_2():
    # (``--out x`` alone was the usage error until --scenario got its default, the shipped a.yaml: it now flies)
    for argv in (["--out"], ["--no-such-option"], ["--rt-priority", "not-a-number"]):
        with pytest.raises(SystemExit) as ei:
            fly_cli.main(argv)
        assert ei.value.code == 2, argv
