"""``config/controller.yaml`` → :class:`companion.control.settings.ControllerConfig`, validated.

Every error is a ``ConfigError`` naming the file, the dotted key, the value and the allowed range; unknown
keys are errors. The dataclasses live in the pure ``companion.control.settings`` so that the controller
never imports YAML.
"""

from __future__ import annotations

import math
from pathlib import Path

from companion.config.errors import ConfigError, Section, load_yaml_mapping
from companion.control.settings import (
    CbfSettings,
    ControllerConfig,
    GainsPerUnit,
    OrientationGains,
    OsqpSettings,
    PositionGains,
    QpSettings,
    controller_config_problems,
    gains_for_airframe,
    gains_per_unit_problems,
)
from companion.model.params import ModelParams

__all__ = ["ControllerConfig", "load_controller_config", "load_airframe", "DEFAULT_CONTROLLER_CONFIG"]

DEFAULT_CONTROLLER_CONFIG = Path(__file__).resolve().parents[2] / "config" / "controller.yaml"


def _pos(sec: Section, name: str) -> float:
    return sec.number(name, lo=0.0, lo_open=True)


def _model(top: Section) -> ModelParams:
    ms = top.section("model")
    model = ModelParams(
        mass_kg=_pos(ms, "mass_kg"),
        inertia_kg_m2=_pos(ms, "inertia_kg_m2"),
        max_thrust_n=_pos(ms, "max_thrust_n"),
        max_moment_nm=_pos(ms, "max_moment_nm"),
        gravity_m_s2=_pos(ms, "gravity_m_s2"),
    )
    ms.finish()
    return model


def load_airframe(path: str | Path) -> ModelParams:
    """An airframe file (config/airframes/*.yaml): ``name``, optional ``description``, and a ``model`` section
    with the keys of config/controller.yaml's."""
    path = Path(path)
    top = Section(path, "", load_yaml_mapping(path))
    top.string("name")
    top.string("description", "")
    model = _model(top)
    top.finish()
    return model


def load_controller_config(path: str | Path = DEFAULT_CONTROLLER_CONFIG,
                           airframe: str | Path | None = None) -> ControllerConfig:
    """Load and validate; with ``airframe`` (an airframe file), its model replaces the file's ``model``
    section and the gains are computed for it (they are given per unit mass and inertia)."""
    path = Path(path)
    f = str(path)
    top = Section(path, "", load_yaml_mapping(path))

    model = _model(top)
    if airframe is not None:
        model = load_airframe(airframe)

    ps = top.section("position")
    q = ps.vector("q_diag", 2)
    for i, v in enumerate(q):
        if not v > 0.0:
            raise ConfigError(f, f"position.q_diag[{i}]", v, "out of range", "(0, inf)")
    k1_per_kg = _pos(ps, "k1_per_kg")
    eps1_per_kg = _pos(ps, "eps1_per_kg")
    position = PositionGains(
        eta1=_pos(ps, "eta1"),
        q_diag=(q[0], q[1]),
        objective=ps.string("objective", choices=("min_norm", "feedforward")),  # type: ignore[arg-type]
        max_tilt_rad=ps.number("max_tilt_rad", lo=0.0, lo_open=True, hi=math.pi / 2, hi_open=True),
    )
    ps.finish()

    os_ = top.section("orientation")
    per_unit = GainsPerUnit(
        k1_per_kg=k1_per_kg,
        eps1_per_kg=eps1_per_kg,
        k2_per_kg_m2=_pos(os_, "k2_per_kg_m2"),
        eps2_per_kg_m2=_pos(os_, "eps2_per_kg_m2"),
        lambda1_accel=_pos(os_, "lambda1_accel"),
    )
    orientation = OrientationGains(
        eta2=_pos(os_, "eta2"),
        lambda2=_pos(os_, "lambda2"),
        theta_rate_c_source=os_.string("theta_rate_c_source", choices=("filtered_difference", "analytic")),  # type: ignore[arg-type]
        theta_rate_filter_tau_s=os_.number("theta_rate_filter_tau_s", lo=0.0, hi=1.0),
    )
    os_.finish()

    cs = top.section("cbf")
    cbf = CbfSettings(
        gamma_h=_pos(cs, "gamma_h"),
        a=cs.number("a", lo=0.0, lo_open=True, hi=10.0),
        gamma_b=_pos(cs, "gamma_b"),
        row_form=cs.string("row_form", choices=("reciprocal", "zeroing")),  # type: ignore[arg-type]
        # optional (older files without it keep the paper's row); units of ĥ̇
        robust_margin=cs.number("robust_margin", 0.0, lo=0.0, hi=1.0e6),
    )
    cs.finish()

    ctl = top.section("control")
    rate_hz = ctl.number("rate_hz", lo=10.0, hi=2000.0)
    ctl.finish()

    qs = top.section("qp")
    backend = qs.string("backend", choices=("daqp", "osqp"))
    residual_tol = qs.number("residual_tol", lo=0.0, lo_open=True, hi=1e-3)
    oq = qs.section("osqp")
    osqp = OsqpSettings(
        eps_abs=oq.number("eps_abs", lo=0.0, lo_open=True, hi=1e-3),
        eps_rel=oq.number("eps_rel", lo=0.0, lo_open=True, hi=1e-3),
        max_iter=int(oq.number("max_iter", lo=1, hi=1_000_000, integer=True)),
        polish=oq.boolean("polish"),
        polish_refine_iter=int(oq.number("polish_refine_iter", lo=0, hi=1000, integer=True)),
        rho=_pos(oq, "rho"),
        adaptive_rho=oq.boolean("adaptive_rho"),
    )
    oq.finish()
    qs.finish()
    top.finish()

    for key, value, problem, allowed in gains_per_unit_problems(per_unit, position.eta1):
        raise ConfigError(f, key, value, problem, allowed)
    position, orientation = gains_for_airframe(per_unit, model, position, orientation)
    cfg = ControllerConfig(
        model=model,
        position=position,
        orientation=orientation,
        per_unit=per_unit,
        cbf=cbf,
        qp=QpSettings(backend=backend, residual_tol=residual_tol, osqp=osqp),  # type: ignore[arg-type]
        rate_hz=rate_hz,
        source=f,
    )
    # holds by construction once the per-unit rules hold (kept as a backstop against a rounding edge)
    for key, value, problem, allowed in controller_config_problems(cfg):
        raise ConfigError(f if airframe is None else f"{f} with {airframe}", key, value, problem, allowed)
    return cfg
