"""Configuration hardening (issue 6): every shipped file loads; every error class, through the real CLI.

Each malformed file is a copy of a shipped one with one key changed (yaml load → change → dump), so the
cases follow the shipped files. Each case runs the real command in a subprocess (``companion simulate``,
``companion fly`` — which loads every file before it opens a socket — or ``sim-vehicle``) and checks:
exit code 3 (ExitCode.CONFIG, distinct from every other failure), exactly one line on stderr, no
traceback, and that the line names the file, the dotted key with the offending value, and the allowed
range or choices.
"""

from __future__ import annotations

import copy
import os
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config.companion import load_companion_config
from companion.config.controller import load_controller_config
from companion.config.scenario import load_scenario
from companion.exit_codes import ExitCode
from sim_vehicle.config import load_scenario_world, load_vehicle_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
SCEN = CONFIG / "scenarios"

# The loader of every shipped top-level file, by the file name's prefix (config/companion_px4.yaml is a
# companion configuration). A file in config/ that matches none fails test_every_shipped_file_is_covered.
LOADER_BY_PREFIX = {
    "companion": load_companion_config,
    "controller": load_controller_config,
    "vehicle": load_vehicle_config,
}
SHIPPED_TOP = sorted(p.name for p in CONFIG.glob("*.yaml"))


def _loader_of(name: str):
    return LOADER_BY_PREFIX.get(name.removesuffix(".yaml").split("_", 1)[0])

EXIT_CONFIG = int(ExitCode.CONFIG)


def test_exit_code_for_configuration_is_distinct():
    codes = [int(c) for c in ExitCode]
    assert EXIT_CONFIG == 3 and codes.count(EXIT_CONFIG) == 1


def test_every_shipped_file_is_covered():
    assert {"companion.yaml", "controller.yaml", "vehicle.yaml"} <= set(SHIPPED_TOP)
    unknown = [n for n in SHIPPED_TOP if _loader_of(n) is None]
    assert not unknown, f"no loader for {unknown}: add its prefix to LOADER_BY_PREFIX"
    assert len(list(SCEN.glob("*.yaml"))) >= 3


@pytest.mark.parametrize("name", SHIPPED_TOP)
def test_shipped_top_level_files_load(name):
    loader = _loader_of(name)
    assert loader is not None and loader(CONFIG / name) is not None


@pytest.mark.parametrize("path", sorted(SCEN.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_load_on_both_sides(path):
    sc = load_scenario(path)
    world = load_scenario_world(path)
    assert sc.name == world.name == path.stem
    assert [o.id for o in sc.obstacles] == [o.id for o in world.obstacles]


def test_shipped_files_agree_on_the_control_rate():
    # `companion fly` runs at the companion file's rate; the shipped controller file's (companion simulate's) is
    # the same, so that simulate and the lockstep demo fly the same periods.
    assert load_companion_config(CONFIG / "companion.yaml").rate_hz == load_controller_config(
        CONFIG / "controller.yaml").rate_hz


# ------------------------------------------------------------------------------------------ editing copies


def _split(dotted: str) -> list[str | int]:
    parts: list[str | int] = []
    for token in dotted.split("."):
        m = re.fullmatch(r"([^\[\]]+)((?:\[\d+\])*)", token)
        assert m, dotted
        parts.append(m.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return parts


def set_key(data: Any, dotted: str, value: Any) -> None:
    *head, last = _split(dotted)
    node = data
    for p in head:
        node = node[p]
    node[last] = value


def get_key(data: Any, dotted: str) -> Any:
    node = data
    for p in _split(dotted):
        node = node[p]
    return node


_ABSENT = object()


@dataclass(frozen=True)
class Case:
    id: str
    kind: str  # which file is broken: scenario | controller | companion | vehicle
    command: str  # simulate | fly | vehicle
    key: str  # dotted key to change (also the key the message must name, unless expect_key says otherwise)
    value: Any = _ABSENT  # the new value (or a function of the shipped value)
    allowed: str = ""  # a substring of the allowed range / choices the message must give
    shipped: str = ""  # the shipped file to start from (default per kind)
    new_key: bool = False  # the key does not exist in the shipped file (unknown-key case)
    expect_key: str | None = None
    expect_value: str | None = None  # the value's text in the message (default: repr(value))
    extra: tuple[str, ...] = field(default_factory=tuple)  # further substrings the message must hold
    malformed: bool = False  # append a line that is not YAML instead of changing a key
    missing: bool = False  # point the command at a file that does not exist

    @property
    def source(self) -> Path:
        if self.shipped:
            return ROOT / self.shipped
        return {
            "scenario": SCEN / "a.yaml",
            "controller": CONFIG / "controller.yaml",
            "companion": CONFIG / "companion.yaml",
            "vehicle": CONFIG / "vehicle.yaml",
        }[self.kind]


BROKEN_YAML_LINE = "broken: [1, 2\n"

CASES = [
    # --- scenario (companion side: simulate and fly) -------------------------------------------------
    Case("scenario-type", "scenario", "simulate", "duration_s", "long", "(0.0, 3600.0]"),
    Case("scenario-unknown-key", "scenario", "simulate", "world.ground_ym", -10.0, "ground_y_m", new_key=True),
    Case("scenario-range", "scenario", "simulate", "initial_state.theta_rad", 4.0, "[-3.14159"),
    Case("scenario-choice", "scenario", "simulate", "reference.type", "circle", "setpoint"),
    Case("scenario-barrier-beta", "scenario", "simulate", "barrier.beta", 0.5, "(1.0, inf)"),
    Case("scenario-sigma-rule", "scenario", "simulate", "barrier.sigma.k1", 2.0, "(0, 1.125)",
         expect_key="obstacles[0].sigma.k1", extra=("(beta-1)*radius^2",)),
    Case("scenario-start-inside-obstacle", "scenario", "simulate", "obstacles[0].center_m", [0.5, 0.5],
         "farther than radius_m = 1.5", expect_key="obstacles[0]", expect_value="'center_m': [0.5, 0.5]",
         extra=("lies inside the obstacle", "'disk'")),
    Case("scenario-moving-start-inside", "scenario", "simulate", "initial_state",
         lambda ini: dict(ini, x_m=-2.4, y_m=0.1), "farther than radius_m = 0.5", shipped="config/scenarios/c.yaml",
         expect_key="obstacles[0]", expect_value="'id': 'mover'", extra=("lies inside the obstacle",)),
    Case("scenario-fly", "scenario", "fly", "obstacles[0].radius_m", -1.5, "(0.0, inf)"),
    Case("scenario-fly-start-inside", "scenario", "fly", "obstacles[0].center_m", [0.2, 0.0],
         "farther than radius_m", expect_key="obstacles[0]", expect_value="'center_m': [0.2, 0.0]"),
    Case("scenario-malformed", "scenario", "simulate", "<file>", malformed=True, allowed="YAML"),
    Case("scenario-missing", "scenario", "simulate", "<file>", missing=True, allowed="existing"),
    # --- scenario (vehicle side: the vehicle's part of the same file) ---------------------------------
    Case("scenario-vehicle-type", "scenario", "vehicle", "duration_s", "long", "(0.0, 3600.0]"),
    Case("scenario-vehicle-unknown-key", "scenario", "vehicle", "initial_state.x", 0.0, "x_m", new_key=True),
    Case("scenario-vehicle-range", "scenario", "vehicle", "initial_state.theta_rad", -4.0, "3.14159"),
    Case("scenario-vehicle-choice", "scenario", "vehicle", "obstacles[0].kind", "cube", "static, moving"),
    # --- controller ---------------------------------------------------------------------------------
    Case("controller-type", "controller", "simulate", "position.k1_per_kg", "six", "(0.0, inf)"),
    Case("controller-type-bool", "controller", "simulate", "qp.osqp.polish", "yes", "true, false"),
    Case("controller-type-vector", "controller", "simulate", "position.q_diag", [1.0], "[x0, ..., x1]"),
    Case("controller-unknown-key", "controller", "simulate", "cbf.gama_h", 2.0, "gamma_h", new_key=True),
    Case("controller-range", "controller", "simulate", "control.rate_hz", 5000.0, "[10.0, 2000.0]"),
    Case("controller-choice", "controller", "simulate", "qp.backend", "cvxpy", "daqp, osqp"),
    Case("controller-gain-sign", "controller", "simulate", "position.k1_per_kg", -6.0, "(0.0, inf)"),
    Case("controller-cbf-class-k-exponent", "controller", "simulate", "cbf.a", 0.0, "(0.0, 10.0]"),
    Case("controller-cbf-class-k-gain", "controller", "simulate", "cbf.gamma_b", -1.0, "(0.0, inf)"),
    Case("controller-cbf-gamma-h", "controller", "simulate", "cbf.gamma_h", 0.0, "(0.0, inf)"),
    Case("controller-cbf-robust-margin", "controller", "simulate", "cbf.robust_margin", -0.1, "[0.0, 1000000.0]"),
    Case("controller-clf-positive-definite", "controller", "simulate", "position.eps1_per_kg", 5.0, "(0, 2.44949)",
         extra=("not positive definite",)),
    Case("controller-clf-rate", "controller", "simulate", "position.eta1", 10.0, "(0, 4]",
         extra=("eta1 <= 2*eps1_per_kg",)),
    Case("controller-clf-orientation", "controller", "simulate", "orientation.eps2_per_kg_m2", 13.0, "(0, 12.6491)"),
    Case("controller-fly", "controller", "fly", "orientation.k2_per_kg_m2", -160.0, "(0.0, inf)"),
    Case("controller-malformed", "controller", "simulate", "<file>", malformed=True, allowed="YAML"),
    Case("controller-missing", "controller", "simulate", "<file>", missing=True, allowed="existing"),
    # --- companion (companion fly: all files are loaded before the link is opened) -------------------
    Case("companion-type", "companion", "fly", "control.rate_hz", "fast", "[10.0, 2000.0]"),
    Case("companion-type-string", "companion", "fly", "link.connect", 14540, "a string"),
    Case("companion-type-integer", "companion", "fly", "link.source_system", 1.5, "[1, 255]"),
    Case("companion-unknown-key", "companion", "fly", "watchdog.stale_s", 0.5, "telemetry_stale_s", new_key=True),
    Case("companion-range", "companion", "fly", "session.command_attempts", 0, "[1, 10]"),
    Case("companion-choice", "companion", "fly", "session.end_action", "crash", "hold, land"),
    Case("companion-cross-field", "companion", "fly", "watchdog.telemetry_stale_s", 0.001, "(0.004, 60]",
         extra=("one control period",)),
    Case("companion-key-file", "companion", "fly", "link.signing.key_file", "no-such.key", "readable key file"),
    Case("companion-malformed", "companion", "fly", "<file>", malformed=True, allowed="YAML"),
    Case("companion-missing", "companion", "fly", "<file>", missing=True, allowed="existing"),
    # --- vehicle (sim-vehicle) ----------------------------------------------------------------------
    Case("vehicle-type", "vehicle", "vehicle", "timing.control_rate_hz", "fast", "(0.0, 1000.0]"),
    Case("vehicle-unknown-key", "vehicle", "vehicle", "wind.gusts", 1.0, "gust_std_n", new_key=True),
    Case("vehicle-range", "vehicle", "vehicle", "mismatch.mass_scale", 20.0, "[0.1, 10.0]"),
    Case("vehicle-negative", "vehicle", "vehicle", "vehicle.mass_kg", -1.0, "(0.0, inf"),
    Case("vehicle-cross-field", "vehicle", "vehicle", "timing.physics_rate_hz", 1100.0, "250 * n"),
    Case("vehicle-key-file", "vehicle", "vehicle", "security.signing_key_file", "no-such.key", "readable file"),
    Case("vehicle-malformed", "vehicle", "vehicle", "<file>", malformed=True, allowed="YAML"),
    Case("vehicle-missing", "vehicle", "vehicle", "<file>", missing=True, allowed="existing"),
]

XFAIL: dict = {}  # known gaps, as strict xfails (none left: sim_vehicle/errors.py now names line and column)


def _build(case: Case, tmp_path: Path) -> Path:
    if case.missing:
        return tmp_path / f"no-such-{case.kind}.yaml"
    data = yaml.safe_load(case.source.read_text())
    text: str
    if case.malformed:
        text = yaml.safe_dump(data, sort_keys=False) + BROKEN_YAML_LINE
    else:
        edited = copy.deepcopy(data)
        if case.new_key:
            with pytest.raises((KeyError, IndexError)):
                get_key(data, case.key)
        else:
            get_key(data, case.key)  # the key exists in the shipped file (the case follows the file)
        value = case.value(get_key(data, case.key)) if callable(case.value) else case.value
        set_key(edited, case.key, value)
        text = yaml.safe_dump(edited, sort_keys=False)
    out = tmp_path / f"{case.kind}-{case.id}.yaml"
    out.write_text(text)
    return out


def _command(case: Case, bad: Path, tmp_path: Path) -> list[str]:
    files = {"scenario": SCEN / "a.yaml", "controller": CONFIG / "controller.yaml",
             "companion": CONFIG / "companion.yaml", "vehicle": CONFIG / "vehicle.yaml"}
    files[case.kind] = bad
    out = str(tmp_path / "out")
    if case.command == "simulate":
        return [sys.executable, "-m", "companion", "simulate", "--scenario", str(files["scenario"]),
                "--controller-config", str(files["controller"]), "--out", out, "--no-plots"]
    if case.command == "fly":
        # a port nobody listens on: a file that wrongly loads ends in the heartbeat timeout (exit 4), not 3
        return [sys.executable, "-m", "companion", "fly", "--connect", "udpin:127.0.0.1:1", "--scenario",
                str(files["scenario"]), "--config", str(files["companion"]), "--controller-config",
                str(files["controller"]), "--out", out]
    assert case.command == "vehicle"
    return [sys.executable, "-m", "sim_vehicle.cli", "--scenario", str(files["scenario"]), "--config",
            str(files["vehicle"]), "--connect", "udpout:127.0.0.1:9", "--out", out, "--speedup", "50",
            "--duration", "0.2"]


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)


def _check_message(case: Case, bad: Path, proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == EXIT_CONFIG, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    msg = lines[0]
    assert "configuration error" in msg
    assert str(bad) in msg  # the file
    key = case.expect_key or case.key
    if case.malformed or case.missing:
        assert f"{key} = {str(bad)!r}" in msg
        if case.malformed:
            broken_at = bad.read_text().splitlines().index(BROKEN_YAML_LINE.strip()) + 1
            m = re.search(r"line (\d+), column \d+", msg)
            assert m and int(m.group(1)) >= broken_at, msg  # where in the file (the parser fails at or after it)
    elif case.expect_value is not None:
        assert f"{key} = " in msg and case.expect_value in msg, msg
    else:
        assert f"{key} = {case.value!r}" in msg, msg  # the dotted key with the offending value
    assert "(allowed: " in msg and case.allowed in msg.split("(allowed: ", 1)[1], msg  # the allowed range
    for s in case.extra:
        assert s in msg, msg
    return msg


@pytest.mark.timeout(90)
@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=XFAIL.get(c.id, ())) for c in CASES])
def test_configuration_error_through_the_cli(case, tmp_path):
    bad = _build(case, tmp_path)
    proc = _run(_command(case, bad, tmp_path))
    _check_message(case, bad, proc)
    assert not (tmp_path / "out" / "summary.json").exists()


def test_every_error_class_is_covered_for_every_loader():
    # the classes of the issue, per loader; a case list that loses one fails here
    def classes(kind: str) -> set[str]:
        out = set()
        for c in CASES:
            if c.kind != kind:
                continue
            if c.malformed:
                out.add("malformed")
            elif c.missing:
                out.add("missing")
            elif c.new_key:
                out.add("unknown")
            elif "-type" in c.id:
                out.add("type")
            else:
                out.add("value")
        return out

    for kind in ("scenario", "controller", "companion", "vehicle"):
        assert {"type", "unknown", "value", "malformed", "missing"} <= classes(kind), kind
    ids = {c.id for c in CASES}
    assert {"scenario-start-inside-obstacle", "controller-clf-rate", "controller-clf-positive-definite",
            "controller-cbf-class-k-exponent", "controller-cbf-class-k-gain"} <= ids


# --------------------------------------------------------------------- cross-file and start-up conditions


@pytest.mark.timeout(90)
def test_fly_runs_at_the_companion_files_control_rate(tmp_path):
    # One control-rate setting: the companion file's control.rate_hz; a controller file with another rate (the
    # rate of companion simulate) is not refused, fly says which rate it runs at and goes on to the vehicle
    # (here a port nobody sends to: the heartbeat timeout, exit 4, not a configuration error).
    data = yaml.safe_load((CONFIG / "companion.yaml").read_text())
    set_key(data, "control.rate_hz", 200.0)
    set_key(data, "session.heartbeat_timeout_s", 1.0)
    other = tmp_path / "companion.yaml"
    other.write_text(yaml.safe_dump(data, sort_keys=False))
    case = Case("rate-from-companion", "companion", "fly", "control.rate_hz", 200.0)
    proc = _run(_command(case, other, tmp_path))
    assert proc.returncode == int(ExitCode.NO_HEARTBEAT), (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    said = [ln for ln in proc.stderr.splitlines() if "control rate 200 Hz from" in ln]
    assert len(said) == 1 and str(other) in said[0] and "control.rate_hz = 250" in said[0], proc.stderr


@pytest.mark.timeout(90)
def test_simulate_refuses_a_start_where_the_barrier_is_not_positive(tmp_path):
    # outside the disk (the loader accepts it) but inside beta*b^2: g_hat(0) < 0, the controller cannot start
    data = yaml.safe_load((SCEN / "a.yaml").read_text())
    r = get_key(data, "obstacles[0].radius_m")
    set_key(data, "obstacles[0].center_m", [0.0, 1.1 * r])
    bad = tmp_path / "a.yaml"
    bad.write_text(yaml.safe_dump(data, sort_keys=False))
    assert load_scenario(bad) is not None
    case = Case("start-g-hat", "scenario", "simulate", "obstacles[0].center_m")
    proc = _run(_command(case, bad, tmp_path))
    assert proc.returncode == EXIT_CONFIG and "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    msg = lines[0]
    assert str(bad) in msg and "'disk'" in msg and "g_hat" in msg and "need >= 0" in msg

