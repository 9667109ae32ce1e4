"""Gains per unit mass and inertia: one controller file fits every airframe.

- golden values: the shipped file gives the bundled vehicle's gains exactly (lockstep figures do not move);
- the CLF rules of math.md hold for every (m, J) on a grid once they hold per unit, and fail on the grid when
  the per-unit rule fails (so the check can fail);
- the commanded accelerations do not depend on m (position level) or J (orientation level): the point of
  the scaling;
- the shipped airframe files load, the controller is built for them, and a bad per-unit rule names its key.
"""

import dataclasses
import pathlib

import numpy as np
import pytest

from companion.config.controller import DEFAULT_CONTROLLER_CONFIG, load_airframe, load_controller_config
from companion.config.errors import ConfigError
from companion.control.controller import SequentialController
from companion.control.position import solve_position_qp
from companion.control.qp import OrientationProblem, QPLimits, solve_without_cbf
from companion.control.reference import RefSample
from companion.control.settings import (
    ControllerConfig,
    GainsPerUnit,
    controller_config_problems,
    gains_for_airframe,
    gains_per_unit_problems,
    with_airframe,
)
from companion.model.params import ModelParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
AIRFRAMES = ROOT / "config" / "airframes"


def test_shipped_file_gives_the_bundled_gains_exactly():
    cfg = load_controller_config(DEFAULT_CONTROLLER_CONFIG)
    assert (cfg.model.mass_kg, cfg.model.inertia_kg_m2) == (1.0, 0.25)
    # bit-exact: the lockstep figures of the bundled vehicle must not move
    assert (cfg.position.k1, cfg.position.eps1, cfg.position.eta1) == (6.0, 2.0, 2.0)
    assert (cfg.orientation.k2, cfg.orientation.eps2, cfg.orientation.eta2) == (40.0, 1.0, 4.0)
    assert (cfg.orientation.lambda1, cfg.orientation.lambda2) == (1.0, 100.0)
    assert cfg.per_unit == GainsPerUnit()
    # and the dataclass defaults (used by tests built from code) are the same controller
    assert (cfg.position, cfg.orientation) == (ControllerConfig().position, ControllerConfig().orientation)


GRID_M = [0.05, 0.3, 1.0, 3.0, 10.0, 80.0]
GRID_J = [1e-4, 0.0023, 0.023, 0.025, 0.25, 3.0]


@pytest.mark.parametrize("m", GRID_M)
@pytest.mark.parametrize("J", GRID_J)
def test_clf_rules_hold_over_a_grid_of_airframes(m, J):
    model = ModelParams(mass_kg=m, inertia_kg_m2=J)
    cfg = with_airframe(ControllerConfig(), model)
    assert controller_config_problems(cfg) == []
    p, o = cfg.position, cfg.orientation
    assert p.eps1**2 < m * p.k1 and p.eta1 <= 2 * p.eps1 / m and o.eps2**2 < J * o.k2
    # near the per-unit boundary too (eps1_per_kg just below sqrt(k1_per_kg), eta1 = 2 eps1_per_kg)
    edge = GainsPerUnit(k1_per_kg=4.0, eps1_per_kg=1.999, k2_per_kg_m2=100.0, eps2_per_kg_m2=9.999)
    pos, ori = gains_for_airframe(edge, model, dataclasses.replace(p, eta1=2 * 1.999), o)
    assert controller_config_problems(dataclasses.replace(cfg, position=pos, orientation=ori)) == []


@pytest.mark.parametrize("m, J", [(1.0, 0.025), (3.0, 0.023), (0.2, 3.0)])
def test_a_failing_per_unit_rule_fails_on_every_airframe(m, J):
    model = ModelParams(mass_kg=m, inertia_kg_m2=J)
    bad = GainsPerUnit(eps1_per_kg=2.5, eps2_per_kg_m2=12.7)  # 6.25 >= 6; 161.29 >= 160
    assert [k for k, *_ in gains_per_unit_problems(bad, eta1=2.0)] == ["position.eps1_per_kg",
                                                                      "orientation.eps2_per_kg_m2"]
    pos, ori = gains_for_airframe(bad, model, ControllerConfig().position, ControllerConfig().orientation)
    cfg = dataclasses.replace(ControllerConfig(model=model), position=pos, orientation=ori)
    assert [k for k, *_ in controller_config_problems(cfg)] == ["position.eps1", "orientation.eps2"]
    assert [k for k, *_ in gains_per_unit_problems(GainsPerUnit(), eta1=4.01)] == ["position.eta1"]


def test_position_level_commands_the_same_acceleration_for_every_mass():
    ref = RefSample((6.0, 9.0), (0.3, -0.2), (0.1, 0.05))
    states = [(0.0, 3.0, 0.4, -0.5, 0.1), (2.0, 5.0, -1.0, 0.7, -0.3), (5.5, 8.5, 0.2, 0.1, 0.05)]
    base = None
    for m in (0.5, 1.0, 3.0):
        model = ModelParams(mass_kg=m, inertia_kg_m2=0.025, max_thrust_n=40.0 * m)
        cfg = with_airframe(ControllerConfig(), model)
        acc = []
        for px, py, vx, vy, th in states:
            r = solve_position_qp(px, py, vx, vy, np.sin(th), np.cos(th), ref, cfg.position, model)
            acc.append((np.array(r.force_n) / m, r.theta_c_rad, r.thrust_cmd_n / m))
        if base is None:
            base = acc
            continue
        for (a0, t0, f0), (a1, t1, f1) in zip(base, acc):
            np.testing.assert_allclose(a1, a0, rtol=1e-12, atol=1e-12)
            assert t1 == pytest.approx(t0, abs=1e-12) and f1 == pytest.approx(f0, rel=1e-12)


def test_orientation_level_commands_the_same_angular_acceleration_for_every_inertia():
    """The row-free orientation QP for airframes that differ in m and J: M/J and (F − F_c)/m agree."""
    out = []
    for m, J in ((1.0, 0.25), (1.0, 0.025), (3.0, 0.023)):
        model = ModelParams(mass_kg=m, inertia_kg_m2=J, max_thrust_n=1e3 * m, max_moment_nm=1e3 * J)
        cfg = with_airframe(ControllerConfig(), model)
        o = cfg.orientation
        e, ed, fc = 0.3, 1.0, 9.81 * m  # the same angle error and rate error on each
        v = 0.5 * J * ed * ed + 0.5 * o.k2 * e * e + o.eps2 * e * ed
        prob = OrientationProblem(fc, -(ed + o.eps2 * e / J), -(o.k2 * e * ed + o.eps2 * ed * ed + o.eta2 * v), ())
        sol = solve_without_cbf(prob, QPLimits(o.lambda1, o.lambda2, model.max_thrust_n, model.max_moment_nm))
        out.append((sol.moment_nm / J, (sol.thrust_n - fc) / m, sol.slack / J))
    for row in out[1:]:
        np.testing.assert_allclose(row, out[0], rtol=1e-9, atol=1e-9)
    assert abs(out[0][0]) > 1.0  # the CLF row is active: a non-trivial command is compared


@pytest.mark.parametrize("name, m, J, fmax, mmax", [
    ("px4_sih_quadx", 1.0, 0.025, 20.0, 2.0),
    ("arducopter_quad", 3.0, 0.023, 75.0, 6.6),
])
def test_shipped_airframes_load_and_build_a_controller(name, m, J, fmax, mmax):
    path = AIRFRAMES / f"{name}.yaml"
    model = load_airframe(path)
    assert (model.mass_kg, model.inertia_kg_m2, model.max_thrust_n, model.max_moment_nm) == (m, J, fmax, mmax)
    cfg = load_controller_config(DEFAULT_CONTROLLER_CONFIG, airframe=path)
    assert cfg.model == model
    assert cfg.position.k1 == pytest.approx(6.0 * m) and cfg.position.eps1 == pytest.approx(2.0 * m)
    assert cfg.orientation.k2 == pytest.approx(160.0 * J) and cfg.orientation.eps2 == pytest.approx(4.0 * J)
    assert cfg.orientation.lambda1 == pytest.approx(16.0 * (J / m) ** 2)
    SequentialController(cfg.model, cfg, [])  # the controller's own checks pass


def test_airframe_file_errors_name_file_and_key(tmp_path):
    p = tmp_path / "af.yaml"
    p.write_text("name: x\nmodel: {mass_kg: 1.0, inertia_kg_m2: -0.1, max_thrust_n: 20.0, max_moment_nm: 2.0, "
                 "gravity_m_s2: 9.81}\n")
    with pytest.raises(ConfigError) as ei:
        load_controller_config(DEFAULT_CONTROLLER_CONFIG, airframe=p)
    assert ei.value.key == "model.inertia_kg_m2" and ei.value.file == str(p)
    p.write_text("name: x\nmass_kg: 1.0\nmodel: {mass_kg: 1.0, inertia_kg_m2: 0.1, max_thrust_n: 20.0, "
                 "max_moment_nm: 2.0, gravity_m_s2: 9.81}\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_airframe(p)
