"""``config/controller.yaml`` → :class:`companion.control.settings.ControllerConfig`, validated.

The dataclasses live in the pure ``companion.control.settings`` so that the controller never imports YAML;
their parameters (bounds, unit, description) are declared here, once. Every error is a ``ConfigError``
naming the file, the line, the dotted key, the value and the allowed range; unknown keys are errors.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Iterable

from companion.config.declare import INTERNAL, ConfigError, Param, Schema, SectionSpec, declare
from companion.control.settings import (
    CbfSettings,
    ControllerConfig,
    EscapeSettings,
    OrientationGains,
    OsqpSettings,
    PositionGains,
    QpSettings,
    controller_config_problems,
)
from companion.model.params import ModelParams
from companion.resources import config_path

__all__ = ["ControllerConfig", "load_controller_config", "DEFAULT_CONTROLLER_CONFIG", "SCHEMA"]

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
)
declare(
    PositionGains,
    k1=Param(**POS, unit="N/m", doc="position gain of V"),
    eps1=Param(**POS, unit="N s/m", doc="cross term of V; eps1^2 < m k1"),
    eta1=Param(**POS, unit="1/s", doc="decay rate of V; eta1 <= 2 eps1 / m"),
    q_diag=Param(**POS, doc="Q = diag(q) in 1/2 f'Qf"),
    objective=Param(choices=("min_norm", "feedforward"),
                    doc="feedforward: 1/2 (f - m a_d)'Q(f - m a_d) (tracks b, c to ~1 cm); min_norm: 1/2 f'Qf "
                        "(the paper)"),
    max_tilt_rad=Param(gt=0.0, lt=math.pi / 2, unit="rad", doc="tilt guard on theta_c"),
)
declare(
    OrientationGains,
    k2=Param(**POS, unit="N m/rad", doc="angle gain of V_th"),
    eps2=Param(**POS, unit="N m s/rad", doc="cross term of V_th; eps2^2 < J k2"),
    eta2=Param(**POS, unit="1/s", doc="decay rate of V_th"),
    lambda1=Param(**POS, doc="QP weight of the thrust"),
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
declare(
    ControllerConfig,
    model=SectionSpec(doc="nominal model used by the controller (the vehicle's true parameters may differ)"),
    position=SectionSpec(), orientation=SectionSpec(), cbf=SectionSpec(),
    qp=SectionSpec(),
    escape=SectionSpec(doc="deadlock detection and escape (docs/deadlock.md); optional: absent keys take the defaults"),
    rate_hz=Param(ge=10.0, le=2000.0, unit="Hz", key="control.rate_hz", doc="control rate"),
    source=INTERNAL,
)
SCHEMA = Schema(ControllerConfig, search=[DEFAULT_CONTROLLER_CONFIG.parent])


def load_controller_config(path: str | Path = DEFAULT_CONTROLLER_CONFIG, *,
                           sets: Iterable[str] = ()) -> ControllerConfig:
    """Read and validate a controller configuration (``sets``: ``key.path=value``). Raises ConfigError."""
    path = Path(path)
    f = str(path)
    cfg: ControllerConfig = SCHEMA.load(path, sets=sets)
    cfg = replace(cfg, source=f)
    for key, value, problem, allowed in controller_config_problems(cfg):
        raise ConfigError(f, key, value, problem, allowed)
    return cfg
