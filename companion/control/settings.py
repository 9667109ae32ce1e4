"""The controller's settings as frozen dataclasses (pure: no YAML here).

``companion.config.controller.load_controller_config`` fills these from ``config/controller.yaml`` and turns
every problem found by :func:`controller_config_problems` into a ``ConfigError`` naming file, key, value and
range. The controller checks the same rules again when it is built from code (``ValueError``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from typing import Literal

from companion.model.params import ModelParams


@dataclass(frozen=True)
class PositionGains:
    """Position-level CLF: V̂ = ½ m|e_v|² + ½ k1|e_x|² + ε1 e_x·e_v, condition V̂̇ + η1 V̂ ≤ 0."""

    k1: float = 6.0
    eps1: float = 2.0
    eta1: float = 2.0
    q_diag: tuple[float, float] = (1.0, 1.0)  # Q = diag(q_diag) in ½ fᵀ Q f
    # min_norm: min ½ fᵀQf (the paper); feedforward: min ½ (f − m p̈_d)ᵀ Q (f − m p̈_d)
    objective: Literal["min_norm", "feedforward"] = "feedforward"
    # tilt guard: |θ_c| is limited to this (and T_y ≤ 0, an inverted request, is always clipped)
    max_tilt_rad: float = 1.4
    # thrust kept for moment authority: F_c = max(T·q, share·|T|) (0: max(T·q, 0), the paper). A multirotor's
    # moment comes from its rotors' thrust differences; at F = 0 it has none and cannot turn back toward θ_c
    # (docs/sitl-px4.md, finding 5). Set at fly time from the companion file's rate_loop.min_thrust_share.
    min_thrust_share: float = 0.0


@dataclass(frozen=True)
class OrientationGains:
    """Orientation-level CLF: V_θ = ½ J ė_θ² + ½ k2 e_θ² + ε2 e_θ ė_θ; QP weights λ1 (thrust), λ2 (slack)."""

    k2: float = 40.0
    eps2: float = 1.0
    eta2: float = 4.0
    lambda1: float = 1.0
    lambda2: float = 100.0
    # θ̇_c (θ̈_c = 0 either way):
    #   filtered_difference: wrapped finite difference of successive θ_c, low-pass with theta_rate_filter_tau_s
    #   analytic: the closed form differentiated along the motion, with p̈ from the thrust last returned
    theta_rate_c_source: Literal["filtered_difference", "analytic"] = "filtered_difference"
    theta_rate_filter_tau_s: float = 0.02


@dataclass(frozen=True)
class GainsPerUnit:
    """The CLF gains per unit mass and inertia: the form in which one controller file fits any airframe.

    Dividing the position CLF by m and the orientation CLF by J leaves forms in accelerations only::

        V̂/m  = ½|e_v|² + ½ k1_per_kg |e_x|² + eps1_per_kg e_x·e_v        (k1_per_kg = ω1², 1/s²; eps1_per_kg 1/s)
        V_θ/J = ½ ė_θ² + ½ k2_per_kg_m2 e_θ² + eps2_per_kg_m2 e_θ ė_θ     (k2_per_kg_m2 = ω2², 1/s²; eps2 1/s)

    so that with ``k1 = m k1_per_kg``, ``eps1 = m eps1_per_kg``, ``k2 = J k2_per_kg_m2``, ``eps2 = J eps2_per_kg_m2``
    the commanded accelerations do not depend on m or J, and the rules of math.md hold for every m, J > 0 as
    soon as they hold per unit: eps1² < m k1 ⇔ eps1_per_kg² < k1_per_kg, eta1 ≤ 2 eps1/m ⇔
    eta1 ≤ 2 eps1_per_kg, eps2² < J k2 ⇔ eps2_per_kg_m2² < k2_per_kg_m2.

    The orientation QP's cost ½ λ1 (F − F_c)² + ½ M² + ½ λ2 δ² is, in accelerations, J² times
    ½ lambda1_accel ((F − F_c)/m)² + ½ (M/J)² + ½ λ2 (δ/J)², hence ``lambda1 = lambda1_accel (J/m)²`` (λ2 is
    unchanged: δ is in units of V_θ̇, which scale with J like M).

    The defaults give the bundled vehicle's (m = 1 kg, J = 0.25 kg m²) gains exactly: k1 = 6, eps1 = 2,
    k2 = 40, eps2 = 1, lambda1 = 1.
    """

    k1_per_kg: float = 6.0
    eps1_per_kg: float = 2.0
    k2_per_kg_m2: float = 160.0
    eps2_per_kg_m2: float = 4.0
    lambda1_accel: float = 16.0


def gains_per_unit_problems(g: GainsPerUnit, eta1: float) -> list["Problem"]:
    """math.md's rules per unit mass / inertia (then they hold for every airframe)."""
    out: list[Problem] = []
    if not g.eps1_per_kg**2 < g.k1_per_kg:
        out.append(("position.eps1_per_kg", g.eps1_per_kg,
                    f"V̂ not positive definite for any mass: eps1_per_kg^2 = {g.eps1_per_kg**2:.6g} must be < "
                    f"k1_per_kg = {g.k1_per_kg:.6g}", f"(0, {g.k1_per_kg ** 0.5:.6g})"))
    if not eta1 <= 2.0 * g.eps1_per_kg:
        out.append(("position.eta1", eta1, f"the position QP can be infeasible where a = 0 unless "
                    f"eta1 <= 2*eps1_per_kg = {2.0 * g.eps1_per_kg:.6g}", f"(0, {2.0 * g.eps1_per_kg:.6g}]"))
    if not g.eps2_per_kg_m2**2 < g.k2_per_kg_m2:
        out.append(("orientation.eps2_per_kg_m2", g.eps2_per_kg_m2,
                    f"V_θ not positive definite for any inertia: eps2_per_kg_m2^2 = {g.eps2_per_kg_m2**2:.6g} "
                    f"must be < k2_per_kg_m2 = {g.k2_per_kg_m2:.6g}", f"(0, {g.k2_per_kg_m2 ** 0.5:.6g})"))
    return out


def gains_for_airframe(g: GainsPerUnit, model: ModelParams, position: "PositionGains",
                       orientation: "OrientationGains") -> tuple["PositionGains", "OrientationGains"]:
    """The absolute gains the controller uses, for the airframe ``model`` (see :class:`GainsPerUnit`)."""
    m = model.mass_kg
    J = model.inertia_kg_m2
    pos = replace(position, k1=m * g.k1_per_kg, eps1=m * g.eps1_per_kg)
    ori = replace(orientation, k2=J * g.k2_per_kg_m2, eps2=J * g.eps2_per_kg_m2,
                  lambda1=g.lambda1_accel * (J / m) ** 2)
    return pos, ori


def with_airframe(cfg: "ControllerConfig", model: ModelParams) -> "ControllerConfig":
    """``cfg`` for another airframe: its model, and the absolute gains recomputed from ``cfg.per_unit``."""
    pos, ori = gains_for_airframe(cfg.per_unit, model, cfg.position, cfg.orientation)
    return replace(cfg, model=model, position=pos, orientation=ori)


@dataclass(frozen=True)
class CbfSettings:
    """B = ĥ^(−a); row form ``reciprocal``: A_F F + A_M M ≥ −C − (γ_B/a) sign(ĥ)|ĥ|^(2a+1);
    ``zeroing``: A_F F + A_M M ≥ −C − γ_B ĥ. α(ĝ) = ĝ, ĥ = γ_h ĝ + ĝ̇.

    ``robust_margin`` (≥ 0, units of ĥ̇, i.e. those of ĥ per second) is added to every row's right-hand
    side: the QP then asks for ĥ̇ ≥ −α(ĥ) + robust_margin on the *estimated* state and nominal model, so that
    an estimation error or model mismatch that makes the true ĥ̇ fall short of the estimate by up to that much
    still leaves the true condition ĥ̇ ≥ −α(ĥ) met. 0 (the default) is the paper's row.

    ``position_barrier`` (default true): the position level filters its net force with a second-order CBF of
    the plain barrier (pole −γ_h, twice) for each obstacle whose ĥ decays under zero input (C < 0) while the
    thrust axis the position level asks for has no authority over it (r·T ≤ 0); see math.md, "The position
    level's barrier". false: the paper's position level."""

    gamma_h: float = 2.0
    a: float = 1.0
    gamma_b: float = 1.0
    row_form: Literal["reciprocal", "zeroing"] = "reciprocal"
    robust_margin: float = 0.0
    position_barrier: bool = True


@dataclass(frozen=True)
class OsqpSettings:
    eps_abs: float = 1e-12
    eps_rel: float = 1e-12
    max_iter: int = 20000
    polish: bool = True
    polish_refine_iter: int = 10
    rho: float = 0.1
    adaptive_rho: bool = True


@dataclass(frozen=True)
class QpSettings:
    backend: Literal["daqp", "osqp"] = "daqp"
    residual_tol: float = 1e-9  # every CBF row must hold to this (absolute, in the row's own units)
    osqp: OsqpSettings = field(default_factory=OsqpSettings)


@dataclass(frozen=True)
class EscapeSettings:
    """Deadlock detection and escape (``companion.control.escape``; ``escape:`` of config/controller.yaml).
    Only the position level's reference changes; the CBF rows and their verification do not."""

    enabled: bool = True  # resolve a stall (detection runs and is logged either way)
    window_s: float = 1.0  # stall window, and the shortest escape
    min_progress_m: float = 0.05  # less progress towards the reference than this over the window: no progress
    min_distance_m: float = 0.2  # no stall is declared this close to the reference
    clearance_m: float = 0.4  # the escape keeps this far outside every augmented safe disk
    lead_m: float = 1.0  # carrot distance ahead along the boundary
    max_duration_s: float = 30.0  # an escape longer than this gives up (the detector re-arms)
    max_reference_speed_m_s: float = 0.5  # no stall is declared while the reference moves faster than this


@dataclass(frozen=True)
class ControllerConfig:
    model: ModelParams = field(default_factory=ModelParams)
    position: PositionGains = field(default_factory=PositionGains)
    orientation: OrientationGains = field(default_factory=OrientationGains)
    cbf: CbfSettings = field(default_factory=CbfSettings)
    qp: QpSettings = field(default_factory=QpSettings)
    escape: EscapeSettings = field(default_factory=EscapeSettings)
    rate_hz: float = 250.0
    source: str = field(default="", compare=False)
    # the form the gains were given in (config/controller.yaml); position/orientation hold them for ``model``
    per_unit: GainsPerUnit = field(default_factory=GainsPerUnit)


# (key, value, problem, allowed)
Problem = tuple[str, object, str, str]

_ROUNDING = 1.0 + 8.0 * sys.float_info.epsilon


def controller_config_problems(cfg: ControllerConfig) -> list[Problem]:
    """The cross-field rules of math.md that a range check on one key cannot express."""
    out: list[Problem] = []
    m = cfg.model.mass_kg
    J = cfg.model.inertia_kg_m2
    p = cfg.position
    o = cfg.orientation
    if not p.eps1**2 < m * p.k1:
        out.append(("position.eps1", p.eps1, f"V̂ not positive definite: eps1^2 = {p.eps1**2:.6g} must be < "
                    f"mass_kg*k1 = {m * p.k1:.6g}", f"(0, {(m * p.k1) ** 0.5:.6g})"))
    # (≤ with a few ulp: eps1 = m eps1_per_kg, and eta1 = 2 eps1_per_kg exactly is allowed per unit)
    if not p.eta1 <= 2.0 * p.eps1 / m * _ROUNDING:
        out.append(("position.eta1", p.eta1, f"the position QP can be infeasible where a = 0 unless "
                    f"eta1 <= 2*eps1/mass_kg = {2.0 * p.eps1 / m:.6g}", f"(0, {2.0 * p.eps1 / m:.6g}]"))
    rm = cfg.cbf.robust_margin
    if not (isinstance(rm, (int, float)) and rm >= 0.0 and rm < float("inf")):
        out.append(("cbf.robust_margin", rm, "the robust margin must be finite and >= 0 (it only tightens rows)",
                    "[0, inf)"))
    if not o.eps2**2 < J * o.k2:
        out.append(("orientation.eps2", o.eps2, f"V_θ not positive definite: eps2^2 = {o.eps2**2:.6g} must be < "
                    f"inertia_kg_m2*k2 = {J * o.k2:.6g}", f"(0, {(J * o.k2) ** 0.5:.6g})"))
    return out


def barrier_problems(beta: float, kind: str, k1: float, k2_per_m: float, k3: float, radius_m: float) -> list[Problem]:
    """σ's rules (math.md): k1σ k2σ > 0, k1σ < (β − 1) b² (strict), k3σ ≥ 0; β > 1."""
    out: list[Problem] = []
    if not beta > 1.0:
        out.append(("beta", beta, "must be > 1", "(1, inf)"))
    if kind not in ("sigma1", "sigma2", "none"):
        out.append(("sigma.kind", kind, "unknown sigma", "sigma1, sigma2, none"))
        return out
    if kind == "none":
        return out
    if not k1 * k2_per_m > 0.0:
        out.append(("sigma.k1*k2_per_m", k1 * k2_per_m, "sigma needs k1*k2 > 0", "(0, inf)"))
    bound = (beta - 1.0) * radius_m**2
    if not k1 < bound:
        out.append(("sigma.k1", k1, f"must be < (beta-1)*radius^2 = {bound:.6g}", f"(0, {bound:.6g})"))
    if not k3 >= 0.0:
        out.append(("sigma.k3", k3, "must be >= 0 (so that sigma(s) >= 0 for s <= 0)", "[0, inf)"))
    return out
