"""config/controller.yaml: the shipped file loads; every rule fails with file, key, value and range."""

import copy
import math
import pathlib

import pytest
import yaml

from companion.config.controller import DEFAULT_CONTROLLER_CONFIG, load_controller_config
from companion.config.errors import ConfigError
from companion.control.settings import ControllerConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())


def _write(tmp_path, data):
    p = tmp_path / "controller.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _with(path_value_pairs):
    d = copy.deepcopy(BASE)
    for dotted, value in path_value_pairs:
        node = d
        *parents, leaf = dotted.split(".")
        for k in parents:
            node = node[k]
        if value is _DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return d


_DELETE = object()


def test_shipped_file_loads_with_math_md_starting_values():
    cfg = load_controller_config(DEFAULT_CONTROLLER_CONFIG)
    assert isinstance(cfg, ControllerConfig)
    assert (cfg.position.k1, cfg.position.eps1, cfg.position.eta1) == (6.0, 2.0, 2.0)
    assert (cfg.orientation.k2, cfg.orientation.eps2, cfg.orientation.eta2) == (40.0, 1.0, 4.0)
    assert (cfg.orientation.lambda1, cfg.orientation.lambda2) == (1.0, 100.0)
    assert (cfg.cbf.gamma_h, cfg.cbf.a, cfg.cbf.gamma_b, cfg.cbf.row_form) == (2.0, 1.0, 1.0, "reciprocal")
    assert (cfg.model.mass_kg, cfg.model.inertia_kg_m2, cfg.model.max_thrust_n, cfg.model.max_moment_nm) == (1, 0.25, 40, 20)
    assert cfg.rate_hz == 250.0 and cfg.qp.backend == "daqp" and cfg.qp.residual_tol == 1e-9


@pytest.mark.parametrize(
    "changes, key, fragment",
    [
        # positive-definite CLFs and the feasibility rule
        ([("position.eps1_per_kg", 2.5)], "position.eps1_per_kg", "positive definite"),  # 6.25 ≥ k1_per_kg = 6
        ([("position.eta1", 4.5)], "position.eta1", "2*eps1_per_kg"),  # > 2·2
        ([("orientation.eps2_per_kg_m2", 12.7)], "orientation.eps2_per_kg_m2", "positive definite"),  # 161.29 ≥ 160
        ([("model.mass_kg", 2.0), ("position.eps1_per_kg", 2.45)], "position.eps1_per_kg", "positive definite"),
        # ranges and types
        ([("model.mass_kg", -1.0)], "model.mass_kg", "out of range"),
        ([("model.max_thrust_n", 0.0)], "model.max_thrust_n", "out of range"),
        ([("position.k1_per_kg", "six")], "position.k1_per_kg", "must be a number"),
        ([("orientation.lambda1_accel", 0.0)], "orientation.lambda1_accel", "out of range"),
        ([("position.q_diag", [1.0, 0.0])], "position.q_diag[1]", "out of range"),
        ([("position.q_diag", [1.0])], "position.q_diag", "list of 2"),
        ([("position.max_tilt_rad", math.pi / 2)], "position.max_tilt_rad", "out of range"),
        ([("position.objective", "lqr")], "position.objective", "unknown choice"),
        ([("cbf.row_form", "linear")], "cbf.row_form", "unknown choice"),
        ([("orientation.theta_rate_c_source", "magic")], "orientation.theta_rate_c_source", "unknown choice"),
        ([("orientation.theta_rate_filter_tau_s", -0.01)], "orientation.theta_rate_filter_tau_s", "out of range"),
        ([("cbf.a", 0.0)], "cbf.a", "out of range"),
        ([("cbf.gamma_h", float("inf"))], "cbf.gamma_h", "finite"),
        ([("control.rate_hz", 5.0)], "control.rate_hz", "out of range"),
        ([("qp.backend", "gurobi")], "qp.backend", "unknown choice"),
        ([("qp.residual_tol", 0.1)], "qp.residual_tol", "out of range"),
        ([("qp.osqp.max_iter", 10.5)], "qp.osqp.max_iter", "integer"),
        ([("qp.osqp.polish", "yes")], "qp.osqp.polish", "boolean"),
        # unknown and missing keys
        ([("position.k_1", 6.0)], "position.k_1", "unknown key"),
        ([("extra", 1)], "extra", "unknown key"),
        ([("cbf.gamma_b", _DELETE)], "cbf.gamma_b", "missing"),
    ],
)
def test_each_rule_fails_naming_file_key_and_value(tmp_path, changes, key, fragment):
    p = _write(tmp_path, _with(changes))
    with pytest.raises(ConfigError) as ei:
        load_controller_config(p)
    err = ei.value
    assert err.key == key
    assert err.file == str(p)
    assert fragment in str(err)
    assert str(p) in str(err) and key in str(err)


def test_boundary_values_that_the_rules_allow(tmp_path):
    # η1 = 2ε1/m exactly is allowed (≤); ε1² just below m k1 too
    cfg = load_controller_config(_write(tmp_path, _with([("position.eta1", 4.0), ("position.eps1_per_kg", 2.44)])))
    assert cfg.position.eta1 == 4.0


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_controller_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_controller_config(bad)
