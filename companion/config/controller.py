"""``config/controller.yaml`` → :class:`companion.control.settings.ControllerConfig`, validated.

The dataclasses live in the pure ``companion.control.settings`` so that the controller never imports YAML;
their parameters (bounds, unit, description) are declared here, once. Every error is a ``ConfigError``
naming the file, the line, the dotted key, the value and the allowed range; unknown keys are errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable

from companion.config.declare import INTERNAL, ConfigError, Param, Schema, SectionSpec, declare
from companion.control.settings import (
    CbfSettings,
    ControllerConfig,
    EscapeSettings,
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
from companion.resources import config_path

__all__ = ["ControllerConfig", "load_controller_config", "load_airframe", "DEFAULT_CONTROLLER_CONFIG", "SCHEMA"]

DEFAULT_CONTROLLER_CONFIG = config_path("controller.yaml")

# The core's spec types (companion/control/settings.py, companion/model/params.py) are declared here, from
# outside: the pure core knows nothing of files. Every key of config/controller.yaml is required.
POS = dict(gt=0.0)

declare(
    ModelParams,
    mass_kg=Param(**POS, unit="kg", doc="m"),
    inertia_kg_m2=Param(**POS, unit="kg m^2", doc="J"),
    max_thrust_n=Param(**POS, unit="N", doc="F_max"),
    max_moment_nm=Param(**POS, unit="N m", doc="M_max"),
    gravity_m_s2=Param(**POS, unit="m/s^2", doc="g"),
    moment_arm_m=Param(0.0, ge=0.0, le=10.0, unit="m",
                       doc="|M| <= arm * min(F, F_max - F) as well (rotor thrust differences); 0: the box alone"),
)
declare(
    PositionGains,
    k1=INTERNAL, eps1=INTERNAL,  # m * k1_per_kg, m * eps1_per_kg (GainsPerUnit below)
    eta1=Param(**POS, unit="1/s", doc="decay rate of V; eta1 <= 2 eps1 / m"),
    q_diag=Param(**POS, doc="Q = diag(q) in 1/2 f'Qf"),
    objective=Param(choices=("min_norm", "feedforward"),
                    doc="feedforward: 1/2 (f - m a_d)'Q(f - m a_d) (tracks b, c to ~1 cm); min_norm: 1/2 f'Qf "
                        "(the paper)"),
    max_tilt_rad=Param(gt=0.0, lt=math.pi / 2, unit="rad", doc="tilt guard on theta_c"),
    min_thrust_share=INTERNAL,  # the companion file's rate_loop.min_thrust_share (companion fly)
)
declare(
    OrientationGains,
    k2=INTERNAL, eps2=INTERNAL,  # J * k2_per_kg_m2, J * eps2_per_kg_m2
    eta2=Param(**POS, unit="1/s", doc="decay rate of V_th"),
    lambda1=INTERNAL,  # lambda1_accel * (J / m)^2
    lambda2=Param(**POS, doc="QP weight of the slack"),
    theta_rate_c_source=Param(choices=("filtered_difference", "analytic"), doc="d(theta_c)/dt"),
    theta_rate_filter_tau_s=Param(ge=0.0, le=1.0, unit="s", doc="low-pass of the filtered_difference estimate"),
)
declare(
    CbfSettings,
    gamma_h=Param(**POS, unit="1/s", doc="h = gamma_h g_hat + d(g_hat)/dt"),
    a=Param(gt=0.0, le=10.0, doc="B = h^-a"),
    gamma_b=Param(**POS, doc="class-K gain of the barrier row"),
    row_form=Param(choices=("reciprocal", "zeroing"), doc="the barrier row's right-hand side"),
    robust_margin=Param(0.0, ge=0.0, le=1.0e6, unit="h/s",
                        doc="added to every row's right-hand side: the QP asks for dh/dt >= -alpha(h) + margin on "
                            "the estimate; 0 = the paper's row (optional)"),
    position_barrier=Param(True, doc="filter the position level's force with the plain barrier where only thrust "
                                     "away from an obstacle can hold it (math.md); false = the paper's position "
                                     "level (optional)"),
)
declare(
    OsqpSettings,
    eps_abs=Param(gt=0.0, le=1e-3, doc="absolute tolerance"),
    eps_rel=Param(gt=0.0, le=1e-3, doc="relative tolerance"),
    max_iter=Param(ge=1, le=1_000_000, doc="iteration limit"),
    polish=Param(doc="polish the solution"),
    polish_refine_iter=Param(ge=0, le=1000, doc="refinement iterations of the polish"),
    rho=Param(**POS, doc="ADMM step"),
    adaptive_rho=Param(doc="adapt rho"),
)
declare(
    QpSettings,
    backend=Param(choices=("daqp", "osqp"),
                  doc="daqp: exact dense active set (default: fastest to meet the residual bar) | osqp"),
    residual_tol=Param(gt=0.0, le=1e-3, doc="every CBF row must hold to this on the input returned"),
    osqp=SectionSpec(doc="used when backend = osqp"),
)
declare(
    EscapeSettings,
    enabled=Param(True, doc="resolve a stall (detection runs and is logged either way)"),
    window_s=Param(1.0, ge=0.05, le=60.0, unit="s", doc="stall window, and the shortest escape"),
    min_progress_m=Param(0.05, ge=0.0, le=10.0, unit="m",
                         doc="less progress towards the reference than this over the window: no progress"),
    min_distance_m=Param(0.2, ge=0.0, le=100.0, unit="m", doc="no stall is declared this close to the reference"),
    clearance_m=Param(0.4, gt=0.0, le=10.0, unit="m", doc="the escape keeps this far outside every augmented safe disk"),
    lead_m=Param(1.0, gt=0.0, le=10.0, unit="m", doc="carrot distance ahead along the boundary"),
    max_duration_s=Param(30.0, gt=0.0, le=3600.0, unit="s", doc="an escape longer than this gives up (the detector re-arms)"),
    max_reference_speed_m_s=Param(0.5, ge=0.0, le=100.0, unit="m/s",
                                  doc="no stall is declared while the reference moves faster than this"),
)
# The CLF gains are given per unit mass and inertia (companion/control/settings.py, GainsPerUnit): one file fits
# every airframe, and the CLF rules, checked per unit, then hold for any m and J.
declare(
    GainsPerUnit,
    k1_per_kg=Param(**POS, unit="1/s^2", key="position.k1_per_kg", doc="k1 = m k1_per_kg (omega1^2)"),
    eps1_per_kg=Param(**POS, unit="1/s", key="position.eps1_per_kg",
                      doc="eps1 = m eps1_per_kg; eps1_per_kg^2 < k1_per_kg"),
    k2_per_kg_m2=Param(**POS, unit="1/s^2", key="orientation.k2_per_kg_m2", doc="k2 = J k2_per_kg_m2 (omega2^2)"),
    eps2_per_kg_m2=Param(**POS, unit="1/s", key="orientation.eps2_per_kg_m2",
                         doc="eps2 = J eps2_per_kg_m2; eps2_per_kg_m2^2 < k2_per_kg_m2"),
    lambda1_accel=Param(**POS, key="orientation.lambda1_accel",
                        doc="QP weight of the thrust in accelerations: lambda1 = lambda1_accel (J/m)^2"),
)
declare(
    ControllerConfig,
    per_unit=SectionSpec(key=""),
    model=SectionSpec(doc="nominal model used by the controller (the vehicle's true parameters may differ)"),
    position=SectionSpec(), orientation=SectionSpec(), cbf=SectionSpec(),
    qp=SectionSpec(),
    escape=SectionSpec(doc="deadlock detection and escape (docs/deadlock.md); optional: absent keys take the defaults"),
    rate_hz=Param(ge=10.0, le=2000.0, unit="Hz", key="control.rate_hz",
                  doc="control rate of companion simulate; companion fly runs at the companion file's"),
    source=INTERNAL,
)
SCHEMA = Schema(ControllerConfig, search=[DEFAULT_CONTROLLER_CONFIG.parent])


@dataclass(frozen=True)
class AirframeFile:
    """config/airframes/*.yaml: a name, a description and the model of config/controller.yaml."""

    name: str
    description: str
    model: ModelParams


declare(
    AirframeFile,
    name=Param(doc="the airframe"),
    description=Param("", doc="where its values come from"),
    model=SectionSpec(doc="replaces the controller file's model; the gains are rescaled for it"),
)
AIRFRAME_SCHEMA = Schema(AirframeFile, search=[DEFAULT_CONTROLLER_CONFIG.parent / "airframes"])


def load_airframe(path: str | Path) -> ModelParams:
    """The model of an airframe file. Raises ConfigError."""
    af: AirframeFile = AIRFRAME_SCHEMA.load(Path(path))
    return af.model


def load_controller_config(path: str | Path = DEFAULT_CONTROLLER_CONFIG, *, sets: Iterable[str] = (),
                           airframe: str | Path | None = None) -> ControllerConfig:
    """Read and validate a controller configuration (``sets``: ``key.path=value``); with ``airframe`` (an
    airframe file) its model replaces the file's and the gains are computed for it. Raises ConfigError."""
    path = Path(path)
    f = str(path)
    cfg: ControllerConfig = SCHEMA.load(path, sets=sets)
    for key, value, problem, allowed in gains_per_unit_problems(cfg.per_unit, cfg.position.eta1):
        raise ConfigError(f, key, value, problem, allowed)
    model = load_airframe(airframe) if airframe is not None else cfg.model
    position, orientation = gains_for_airframe(cfg.per_unit, model, cfg.position, cfg.orientation)
    cfg = replace(cfg, model=model, position=position, orientation=orientation, source=f)
    # holds by construction once the per-unit rules hold (kept as a backstop against a rounding edge)
    for key, value, problem, allowed in controller_config_problems(cfg):
        raise ConfigError(f if airframe is None else f"{f} with {airframe}", key, value, problem, allowed)
    return cfg
