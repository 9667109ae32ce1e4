"""One declaration per parameter (companion/config/declare.py, the same file as sim_vehicle/declare.py):
every problem of a file reported at once with file, line, key, value and range; override files (``base:``);
``--set key.path=value`` on both programs; the shipped YAML documents every key from the declaration."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.cli import fly as fly_cli
from companion.config import companion as comp_cfg
from companion.config import controller as ctrl_cfg
from companion.config import declare
from companion.config.companion import load_companion_config
from companion.config.controller import load_controller_config
from companion.config.errors import ConfigError
from companion.exit_codes import ExitCode
from sim_vehicle import config as veh_cfg
from sim_vehicle import declare as veh_declare
from sim_vehicle.cli import main as vehicle_main
from sim_vehicle.config import VehicleConfig, load_vehicle_config
from sim_vehicle.errors import VehicleConfigError

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
SCEN_A = CONFIG / "scenarios" / "a.yaml"

# (schema, the reference file that must hold every key, every shipped file of that kind)
KINDS = {
    "companion": (comp_cfg.SCHEMA, CONFIG / "companion.yaml", sorted(CONFIG.glob("companion*.yaml"))),
    "controller": (ctrl_cfg.SCHEMA, CONFIG / "controller.yaml", sorted(CONFIG.glob("controller*.yaml"))),
    "vehicle": (veh_cfg.SCHEMA, CONFIG / "vehicle.yaml", sorted(CONFIG.glob("vehicle*.yaml"))),
}


def test_the_two_copies_of_the_declaration_module_are_the_same_file():
    # sim_vehicle never imports companion, so the module exists twice; they must not drift apart
    a = (ROOT / "companion" / "config" / "declare.py").read_bytes()
    b = (ROOT / "sim_vehicle" / "declare.py").read_bytes()
    assert a == b, "copy companion/config/declare.py over sim_vehicle/declare.py"


def test_every_shipped_file_belongs_to_a_kind():
    covered = {p for _, _, files in KINDS.values() for p in files}
    assert set(CONFIG.glob("*.yaml")) == covered


# ---------------------------------------------------------------------------------------- documentation


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_reference_file_documents_every_key_with_unit_and_range(kind):
    schema, reference, _ = KINDS[kind]
    assert declare.undocumented(schema, reference.read_text(), complete=True) == []


@pytest.mark.parametrize("path", [p for _, _, files in KINDS.values() for p in files], ids=lambda p: p.name)
def test_every_key_of_every_shipped_file_is_documented(path):
    schema = next(s for s, _, files in KINDS.values() if path in files)
    assert declare.undocumented(schema, path.read_text(), complete=False) == []


def test_the_documentation_check_can_fail():
    schema, reference, _ = KINDS["companion"]
    text = reference.read_text()
    assert "[s] (0.0, 3600.0]" in text
    broken = text.replace("[s] (0.0, 3600.0]", "seconds", 1)
    assert any("session.hover_s" in p for p in declare.undocumented(schema, broken, complete=True))
    dropped = "\n".join(ln for ln in text.splitlines() if not ln.strip().startswith("hover_s:"))
    assert any("session.hover_s: not in the file" in p for p in declare.undocumented(schema, dropped, complete=True))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_rewriting_the_comments_keeps_every_value_and_is_idempotent(kind):
    schema, reference, _ = KINDS[kind]
    text = reference.read_text()
    once = declare.document(schema, text)
    assert yaml.safe_load(once) == yaml.safe_load(text)
    assert declare.document(schema, once) == once
    # the shipped file is what the generator writes (regenerate it after changing a declaration)
    assert once == text


def test_the_doc_head_is_unit_and_range():
    leaf = comp_cfg.SCHEMA.by_path[("session", "hover_s")]
    assert declare.doc_head(leaf) == "[s] (0.0, 3600.0]"
    assert declare.doc_head(comp_cfg.SCHEMA.by_path[("session", "end_action")]) == "hold | land | hover | park"
    assert declare.doc_head(ctrl_cfg.SCHEMA.by_path[("position", "q_diag")]) == "2 numbers, each in (0.0, inf)"
    assert declare.doc_head(veh_cfg.SCHEMA.by_path[("security", "require_signing")]) == "true | false | null"


# ---------------------------------------------------------------------------------------------- defaults


def test_vehicle_defaults_are_the_declared_ones():
    assert veh_cfg.SCHEMA.defaults() == VehicleConfig() == load_vehicle_config(None)
    assert load_vehicle_config(CONFIG / "vehicle.yaml") == VehicleConfig()


def test_companion_optional_sections_default_to_their_declarations():
    full = load_companion_config(CONFIG / "companion.yaml")
    data = yaml.safe_load((CONFIG / "companion.yaml").read_text())
    for key in ("hover_estimator", "autopilot", "latency_compensation", "plane", "out_of_plane"):
        data.pop(key)
    data["session"].pop("hover_s")
    cfg = comp_cfg.SCHEMA.load(None, data=data)
    assert dataclasses.replace(cfg, link=full.link, source=full.source) == full


def test_every_field_is_declared_or_internal():
    # Schema() refuses a field that is neither param(), section() nor internal(); the trees cover every field
    for schema in (comp_cfg.SCHEMA, ctrl_cfg.SCHEMA, veh_cfg.SCHEMA):
        assert len(schema.leaves) == len({lf.path for lf in schema.leaves}) > 10

    @dataclasses.dataclass(frozen=True)
    class Bad:
        x: float = 1.0

    with pytest.raises(TypeError, match="not declared"):
        declare.Schema(Bad)


# ------------------------------------------------------------------------------------ errors, all at once


def _write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_misspelt_required_key_reports_the_unknown_and_the_missing_key_together(tmp_path):
    text = (CONFIG / "companion.yaml").read_text()
    assert "  end_action: hold" in text
    p = _write(tmp_path, text.replace("  end_action: hold", "  end_acton: hold"))
    with pytest.raises(ConfigError) as ei:
        load_companion_config(p)
    e = ei.value
    assert [(q.key, q.problem) for q in e.problems] == [
        ("session.end_acton", "unknown key"), ("session.end_action", "required key is missing")]
    msg = str(e)
    assert len(msg.splitlines()) == 1
    assert "session.end_acton = 'hold': unknown key (allowed: " in msg and "end_action" in msg
    assert "session.end_action = None: required key is missing (allowed: hold, land, hover, park)" in msg
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("  end_action: hold"))
    assert f"{p}:{line}:3: session.end_acton" in msg  # where the unknown key is


def test_controller_and_vehicle_report_unknown_and_missing_together(tmp_path):
    text = (CONFIG / "controller.yaml").read_text().replace("  gamma_b:", "  gama_b:")
    with pytest.raises(ConfigError) as ei:
        load_controller_config(_write(tmp_path, text))
    assert [q.key for q in ei.value.problems] == ["cbf.gama_b", "cbf.gamma_b"]
    # the vehicle: every key optional, so only the unknown one (and the other problems of the file)
    p = _write(tmp_path, "vehicle: {mas_kg: 1.0, inertia_kg_m2: -1}\nmismatch: {mass_scale: 20}\n", "v.yaml")
    with pytest.raises(VehicleConfigError) as ei:
        load_vehicle_config(p)
    assert [(q.key, q.problem) for q in ei.value.problems] == [
        ("vehicle.mas_kg", "unknown key"), ("vehicle.inertia_kg_m2", "out of range"),
        ("mismatch.mass_scale", "out of range")]
    assert "mismatch.mass_scale = 20: out of range (allowed: [0.1, 10.0])" in str(ei.value)


def test_every_problem_of_a_file_in_one_line_with_line_and_column(tmp_path):
    data = yaml.safe_load((CONFIG / "companion.yaml").read_text())
    data["rate_loop"]["tau_s"] = 5.0
    data["link"]["target_system"] = 0
    data["session"]["end_action"] = "crash"
    data["estimator"]["position_sigma_m"] = float("nan")
    p = _write(tmp_path, yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError) as ei:
        load_companion_config(p)
    probs = {q.key: q for q in ei.value.problems}
    assert set(probs) == {"rate_loop.tau_s", "link.target_system", "session.end_action", "estimator.position_sigma_m"}
    assert probs["link.target_system"].allowed == "[1, 255]"
    assert probs["session.end_action"].problem == "unknown choice"
    assert probs["estimator.position_sigma_m"].problem == "must be finite"
    lines = p.read_text().splitlines()
    q = probs["rate_loop.tau_s"]
    assert lines[q.line - 1][q.column - 1:].startswith("tau_s: 5.0")
    assert len(str(ei.value).splitlines()) == 1


def test_a_mistyped_section_and_a_null_section(tmp_path):
    text = (CONFIG / "companion.yaml").read_text()
    data = yaml.safe_load(text)
    data["hover_estimator"] = None  # written as "hover_estimator:" with nothing under it: the defaults
    cfg = load_companion_config(_write(tmp_path, yaml.safe_dump(data)))
    assert cfg.hover_estimator == comp_cfg.HoverEstimatorSettings()
    data["plane"] = [1, 2]
    with pytest.raises(ConfigError) as ei:
        load_companion_config(_write(tmp_path, yaml.safe_dump(data)))
    assert (ei.value.key, ei.value.problem) == ("plane", "must be a mapping")


# ------------------------------------------------------------------------------------------- override files


def test_an_override_file_holds_only_the_keys_that_differ(tmp_path):
    base = load_companion_config(CONFIG / "companion.yaml")
    over = _write(tmp_path, f"base: {CONFIG / 'companion.yaml'}\nsession:\n  end_action: hover\n  hover_s: 4.0\n")
    cfg = load_companion_config(over)
    assert cfg.session == dataclasses.replace(base.session, end_action="hover", hover_s=4.0)
    assert dataclasses.replace(cfg, session=base.session, source=base.source) == base


def test_the_shipped_override_files_equal_the_complete_files_they_replace():
    base = load_companion_config(CONFIG / "companion.yaml")
    px4 = load_companion_config(CONFIG / "companion_px4.yaml")
    assert px4.thrust_map == comp_cfg.ThrustMap("hover", 40.0, 0.49, 0.0, True)  # SIH: m g / 20 N
    # tau_s 0.1: PX4's rate loop with SIH's motor lag, fitted to recorded flights (docs/sitl-px4.md)
    assert (px4.tau_s, px4.autopilot.profile, px4.estimator.held_before_mission) == (0.1, "px4", False)
    g = px4.out_of_plane.gains  # the lateral hold with integral action and the rate from positions, its gains
    # for PX4's dead time (wn 1.25 rad/s, damping 0.7: docs/sitl-px4.md, session 6; tests/test_lateral_hold.py)
    assert (g.lateral_kp_per_s2, g.lateral_kd_per_s, g.lateral_ki_per_s3, g.max_integral_roll_rad,
            g.lateral_rate_source) == (1.5625, 1.75, 0.44, 0.1, "positions")
    assert dataclasses.replace(g, lateral_kp_per_s2=6.25, lateral_kd_per_s=5.0, lateral_ki_per_s3=0.0,
                               max_integral_roll_rad=0.0, lateral_rate_source="reported") == base.out_of_plane.gains
    assert px4.session == base.session and px4.watchdog == base.watchdog
    ap = load_companion_config(CONFIG / "companion_ardupilot.yaml")
    assert (ap.link.connect, ap.thrust_map.hover_thrust, ap.autopilot.profile) == ("tcp:127.0.0.1:5760", 0.39,
                                                                                    "ardupilot")  # copter.parm


def test_a_copied_override_file_finds_its_base_in_the_shipped_folder(tmp_path):
    copy = _write(tmp_path, (CONFIG / "companion_3d.yaml").read_text(), "companion_3d.yaml")
    assert load_companion_config(copy).thrust_map.curve_factor == 0.3


def test_errors_name_the_file_the_bad_value_came_from(tmp_path):
    base = _write(tmp_path, (CONFIG / "companion.yaml").read_text().replace("hover_s: 10.0", "hover_s: -1.0"),
                  "base.yaml")
    over = _write(tmp_path, "base: base.yaml\nsession:\n  command_attempts: 99\n", "over.yaml")
    with pytest.raises(ConfigError) as ei:
        load_companion_config(over)
    by_key = {q.key: q for q in ei.value.problems}
    assert by_key["session.command_attempts"].file == str(over) and by_key["session.command_attempts"].line == 3
    assert by_key["session.hover_s"].file == str(base)
    assert f"{base}:" in str(ei.value) and f"{over}:3:3: session.command_attempts = 99" in str(ei.value)


def test_a_bad_or_looping_base(tmp_path):
    p = _write(tmp_path, "base: nowhere.yaml\n")
    with pytest.raises(ConfigError, match="file not found") as ei:
        load_companion_config(p)
    assert ei.value.key == "base"
    a = _write(tmp_path, "base: b.yaml\n", "a.yaml")
    _write(tmp_path, "base: a.yaml\n", "b.yaml")
    with pytest.raises(ConfigError, match="name each other"):
        load_companion_config(a)


def test_a_vehicle_override_file(tmp_path):
    p = _write(tmp_path, "base: vehicle_3d.yaml\nmismatch: {mass_scale: 1.2}\n", "v.yaml")
    cfg = load_vehicle_config(p)
    assert cfg.dynamics == "3d" and cfg.mismatch.mass_scale == 1.2
    assert cfg.dynamics_3d == load_vehicle_config(CONFIG / "vehicle_3d.yaml").dynamics_3d


# ------------------------------------------------------------------------------------------------- --set


def test_set_changes_one_key_with_a_yaml_value():
    cfg = load_companion_config(CONFIG / "companion.yaml",
                                sets=["session.hover_s=5", "link.signing.link_id=3", "session.end_action=park"])
    assert (cfg.session.hover_s, cfg.link.signing_link_id, cfg.session.end_action) == (5.0, 3, "park")
    c = load_controller_config(sets=["position.q_diag=[2.0, 3]", "qp.osqp.polish=false"])
    assert c.position.q_diag == (2.0, 3.0) and c.qp.osqp.polish is False
    v = load_vehicle_config(None, sets=["wind.force_n=[1.5, 0]", "timing.control_rate_hz=125"])
    assert v.wind.force_n == (1.5, 0.0)
    assert v.sensors.position_rate_hz == 125.0  # the streams follow the control rate unless set


@pytest.mark.parametrize(
    "assignment, key, fragment",
    [
        ("session.hover_s=-1", "session.hover_s", "out of range (allowed: (0.0, 3600.0])"),
        ("session.hover_s=soon", "session.hover_s", "must be a number"),
        ("session.hovr_s=5", "session.hovr_s", "unknown key"),
        ("session.end_action=crash", "session.end_action", "unknown choice (allowed: hold, land, hover, park)"),
        ("session=5", "session", "must be a mapping"),
        ("hover_s", "hover_s", "key.path=value"),
        ("session.hover_s.x=1", "session.hover_s", "is not a section"),
    ],
)
def test_set_is_validated_like_the_file(assignment, key, fragment):
    with pytest.raises(ConfigError) as ei:
        load_companion_config(CONFIG / "companion.yaml", sets=[assignment])
    assert ei.value.key == key and fragment in str(ei.value)
    assert ei.value.file == f"--set {assignment}" and str(ei.value).startswith(f"--set {assignment}: {key}")


def test_fly_set_error_exits_3(tmp_path, capsys):
    rc = fly_cli.main(["--scenario", str(SCEN_A), "--out", str(tmp_path / "o"), "--set", "watchdog.max_angle_sigma_rad=0",
                       "--set-controller", "cbf.a=11"])
    assert rc == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "--set watchdog.max_angle_sigma_rad=0: watchdog.max_angle_sigma_rad = 0: out of range (allowed: (0.0, 10.0])" in err
    rc = fly_cli.main(["--scenario", str(SCEN_A), "--out", str(tmp_path / "o"), "--set-controller", "cbf.a=11"])
    assert rc == ExitCode.CONFIG
    assert "--set cbf.a=11: cbf.a = 11: out of range (allowed: (0.0, 10.0])" in capsys.readouterr().err


def test_sim_vehicle_set_error_exits_3_with_one_line(tmp_path, capsys):
    code = vehicle_main(["--scenario", str(SCEN_A), "--connect", "udpout:127.0.0.1:9", "--out", str(tmp_path / "o"),
                         "--set", "mismatch.mass_scale=20", "--set", "vehicle.mas_kg=1"])
    assert code == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "vehicle.mas_kg = 1: unknown key" in err
    assert "mismatch.mass_scale = 20: out of range (allowed: [0.1, 10.0])" in err


def test_sim_vehicle_set_reaches_the_vehicle(tmp_path, monkeypatch):
    import sim_vehicle.cli as cli

    seen = {}

    class Server:  # stands in for VehicleServer: keeps the configuration it is given, then cannot open
        def __init__(self, cfg, *args, **kwargs):
            seen["cfg"] = cfg

        def open(self):
            raise OSError("not opened in this test")

        def request_stop(self, reason):
            pass

        def close(self):
            pass

    monkeypatch.setattr(cli, "VehicleServer", Server)
    cli.main(["--scenario", str(SCEN_A), "--connect", "udpout:127.0.0.1:9", "--out", str(tmp_path / "o"),
              "--config", str(CONFIG / "vehicle_3d.yaml"), "--set", "mismatch.mass_scale=1.25",
              "--set", "dynamics_3d.gust.force_n=2"])
    cfg = seen["cfg"]
    assert cfg.dynamics == "3d" and cfg.mismatch.mass_scale == 1.25 and cfg.dynamics_3d.gust.force_n == 2.0


def test_demo_validates_its_sets_before_starting_anything(tmp_path, capsys):
    from companion.lab import demo

    rc = demo.main(["--out", str(tmp_path / "d"), "--set-vehicle", "timing.physics_rate_hz=1100"])
    assert rc == ExitCode.CONFIG
    assert "timing.physics_rate_hz = 1100" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


# --------------------------------------------------------------------------------------- the core's types


def test_the_core_spec_types_are_declared_from_the_config_layer():
    from companion.control.settings import PositionGains
    from companion.model.params import ModelParams

    leaf = ctrl_cfg.SCHEMA.by_path[("model", "mass_kg")]
    assert leaf.param.unit == "kg" and leaf.range_text() == "(0.0, inf)"
    cfg = load_controller_config()
    assert isinstance(cfg.model, ModelParams) and isinstance(cfg.position, PositionGains)
    assert ctrl_cfg.SCHEMA.by_path[("position", "max_tilt_rad")].param.lt == pytest.approx(math.pi / 2)


# --------------------------------------------------------------------------------- scenarios, both readers


def test_a_scenario_with_a_misspelt_key_reports_unknown_and_missing_on_both_sides(tmp_path):
    from companion.config.scenario import load_scenario
    from sim_vehicle.config import load_scenario_world

    text = SCEN_A.read_text()
    assert "    radius_m: 1.5" in text
    p = _write(tmp_path, text.replace("    radius_m: 1.5", "    radus_m: 1.5"), "s.yaml")
    for load, error in ((load_scenario, ConfigError), (load_scenario_world, VehicleConfigError)):
        with pytest.raises(error) as ei:
            load(p)
        assert [(q.key, q.problem) for q in ei.value.problems] == [
            ("obstacles[0].radus_m", "unknown key"), ("obstacles[0].radius_m", "required key is missing")], load
        assert "radius_m" in ei.value.problems[0].allowed


def test_every_unknown_key_of_a_scenario_section_in_one_error(tmp_path):
    from companion.config.scenario import load_scenario

    text = SCEN_A.read_text().replace("duration_s: 12.0", "duration_s: 12.0\nduraton_s: 1\nnmae: x")
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, text, "s.yaml"))
    assert [q.key for q in ei.value.problems] == ["duraton_s", "nmae"]
