"""The augmented control barrier function of one disk obstacle (math.md, "Obstacle j and the augmented
barrier"), for static and moving obstacles with a possibly time-varying radius.

Per obstacle, with r = p − c(t), q = (sinθ, cosθ), q⊥ = (cosθ, −sinθ), s = r·q, p = r·q⊥, v = ṙ·q, w = ṙ·q⊥::

    g  = |r|² − β b²                 ĝ = g − σ(s)
    ĝ̇  = 2 r·ṙ − 2βbḃ − σ'(s)(pθ̇ + v)
    ĥ  = γ_h ĝ + ĝ̇                   (α(ĝ) = ĝ)
    ĥ̇  = A_F F + A_M M + C

Everything here works on Python floats with ``math`` (a 2-vector in numpy costs more than the arithmetic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from companion.control.settings import barrier_problems
from companion.control.spec import BarrierConfig
from companion.model.params import ModelParams


@dataclass(frozen=True)
class ObstacleState:
    """What the controller knows of obstacle ``id`` at one instant (filled by the runtime's trackers, or
    from the scenario's analytic motion in the perfect-information simulator)."""

    id: str
    center_m: tuple[float, float]
    velocity_m_s: tuple[float, float] = (0.0, 0.0)
    accel_m_s2: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 1.0
    radius_rate_m_s: float = 0.0
    radius_accel_m_s2: float = 0.0


# --- σ and its derivatives --------------------------------------------------------------------------

SIGMA_KINDS = ("sigma1", "sigma2", "none")


def sigma_terms(kind: str, k1: float, k2: float, k3: float, s: float) -> tuple[float, float, float]:
    """(σ(s), σ'(s), σ''(s)).

    sigma1: σ = k1 (e^z − 1)/(e^z + 1), z = k3 − k2 s, i.e. k1 tanh(w) with w = z/2 (the paper's eq. 7).
    sigma2: σ = (2 k1/π) atan(k3 − k2 s): the paper's −a1 atan(a2 s + a3) with a1 = 2k1/π, a2 = k2, a3 = −k3,
            scaled so that both kinds are bounded by k1 and obey the same configuration rules.
    none:   σ ≡ 0 (the plain CBF g, which loses the moment in ĥ̇: A_M = 0).
    """
    if kind == "sigma1":
        w = 0.5 * (k3 - k2 * s)
        th = math.tanh(w)
        sech2 = 1.0 - th * th
        return k1 * th, -0.5 * k1 * k2 * sech2, -0.5 * k1 * k2 * k2 * sech2 * th
    if kind == "sigma2":
        u = k3 - k2 * s
        c = 2.0 * k1 / math.pi
        d = 1.0 + u * u
        return c * math.atan(u), -c * k2 / d, -2.0 * c * k2 * k2 * u / (d * d)
    if kind == "none":
        return 0.0, 0.0, 0.0
    raise ValueError(f"sigma kind {kind!r}: unknown (allowed: {', '.join(SIGMA_KINDS)})")


class BarrierTerms(NamedTuple):
    """One obstacle's barrier at one instant. The CBF row is A_F F + A_M M ≥ rhs (rhs set by the controller)."""

    g: float  # |r|² − β b²  (m²)
    g_hat: float  # ĝ
    g_hat_dot: float  # ĝ̇
    h: float  # ĥ = γ_h ĝ + ĝ̇
    a_f: float  # ∂ĥ̇/∂F
    a_m: float  # ∂ĥ̇/∂M
    c: float  # the input-free part of ĥ̇
    s: float  # r·q
    p: float  # r·q⊥


class AugmentedBarrier:
    """β and σ of one obstacle (from a scenario ``BarrierConfig``), evaluated against ``ObstacleState``s."""

    __slots__ = ("beta", "kind", "sigma_k1", "sigma_k2_per_m", "sigma_k3", "gamma_h", "_m", "_J", "_g")

    def __init__(self, barrier: BarrierConfig, model: ModelParams, gamma_h: float) -> None:
        sigma_cfg = barrier.sigma
        self.beta = float(barrier.beta)
        self.kind = str(sigma_cfg.kind)
        # σ's own gains (sigma.k1, sigma.k2_per_m, sigma.k3), apart from the CLF gains k1, k2 of the levels
        self.sigma_k1 = float(sigma_cfg.k1)
        self.sigma_k2_per_m = float(sigma_cfg.k2_per_m)
        self.sigma_k3 = float(sigma_cfg.k3)
        if self.kind not in SIGMA_KINDS:
            raise ValueError(f"barrier sigma.kind = {self.kind!r}: unknown (allowed: {', '.join(SIGMA_KINDS)})")
        if not (math.isfinite(gamma_h) and gamma_h > 0.0):
            raise ValueError(f"gamma_h = {gamma_h!r}: must be > 0")
        self.gamma_h = float(gamma_h)
        self._m = model.mass_kg
        self._J = model.inertia_kg_m2
        self._g = model.gravity_m_s2

    def problems(self, radius_m: float) -> list[tuple[str, object, str, str]]:
        """σ's configuration rules for this barrier around a disk of ``radius_m`` (empty: fine)."""
        return barrier_problems(self.beta, self.kind, self.sigma_k1, self.sigma_k2_per_m, self.sigma_k3, radius_m)

    def terms(self, x: Sequence[float], ob: ObstacleState) -> BarrierTerms:
        """ĝ, ĥ and (A_F, A_M, C) at state ``x`` = (x, y, θ, ẋ, ẏ, θ̇) for obstacle state ``ob``."""
        th = x[2]
        st = math.sin(th)
        ct = math.cos(th)
        return self.terms_at(x[0], x[1], st, ct, x[3], x[4], x[5], ob)

    def terms_at(
        self, px: float, py: float, st: float, ct: float, vx: float, vy: float, theta_rate: float,
        ob: ObstacleState,
    ) -> BarrierTerms:
        """As :meth:`terms`, at position (px, py), velocity (vx, vy) and θ̇ = ``theta_rate``, with st = sinθ
        and ct = cosθ already computed (shared across obstacles)."""
        cx, cy = ob.center_m
        cvx, cvy = ob.velocity_m_s
        cax, cay = ob.accel_m_s2
        b = ob.radius_m
        bd = ob.radius_rate_m_s
        bdd = ob.radius_accel_m_s2
        beta = self.beta
        grav = self._g

        rx = px - cx
        ry = py - cy
        rdx = vx - cvx
        rdy = vy - cvy
        s = rx * st + ry * ct
        p = rx * ct - ry * st
        v = rdx * st + rdy * ct
        w = rdx * ct - rdy * st
        sigma, dsigma, ddsigma = sigma_terms(self.kind, self.sigma_k1, self.sigma_k2_per_m, self.sigma_k3, s)

        g = rx * rx + ry * ry - beta * b * b
        g_hat = g - sigma
        sdot = p * theta_rate + v
        g_hat_dot = 2.0 * (rx * rdx + ry * rdy) - 2.0 * beta * b * bd - dsigma * sdot
        gh = self.gamma_h
        h = gh * g_hat + g_hat_dot

        a_f = (2.0 * s - dsigma) / self._m
        a_m = p * dsigma / self._J
        c = (
            gh * g_hat_dot
            + 2.0 * (rdx * rdx + rdy * rdy)
            - 2.0 * grav * ry
            - 2.0 * (rx * cax + ry * cay)
            - 2.0 * beta * (bd * bd + b * bdd)
            - ddsigma * sdot * sdot
            - dsigma * theta_rate * (2.0 * w - s * theta_rate)
            + dsigma * grav * ct
            + dsigma * (st * cax + ct * cay)
        )
        return BarrierTerms(g, g_hat, g_hat_dot, h, a_f, a_m, c, s, p)


def clearance_m(px: float, py: float, ob: ObstacleState) -> float:
    """Distance from the vehicle's position to the physical disk (negative inside it)."""
    return math.hypot(px - ob.center_m[0], py - ob.center_m[1]) - ob.radius_m


# --- the position level's barrier (math.md, "The position level's barrier") --------------------------

class PositionBarrierRow(NamedTuple):
    """One obstacle's row on the position level's net force f: n·f ≥ rhs."""

    n_x: float  # ∂ḣ_p/∂f_x = 2 r_x / m
    n_y: float  # ∂ḣ_p/∂f_y = 2 r_y / m
    rhs: float
    h: float  # h_p = γ g + ġ
    h_dot_free: float  # ḣ_p at f = 0 (the input-free part)


def position_barrier_row(
    px: float, py: float, vx: float, vy: float, ob: ObstacleState, beta: float, gamma: float, mass_kg: float,
) -> PositionBarrierRow:
    """The second-order (exponential) CBF of the plain barrier g = |r|² − β b² on the double integrator
    m p̈ = f, with a double pole at −γ::

        h_p = γ g + ġ,            ġ = 2 r·ṙ − 2 β b ḃ
        ḣ_p = (2 r/m)·f + γ ġ + 2|ṙ|² − 2 r·c̈ − 2 β (ḃ² + b b̈)
        row:  ḣ_p ≥ −γ h_p   ⇔   (2 r/m)·f ≥ −γ ġ − 2|ṙ|² + 2 r·c̈ + 2 β (ḃ² + b b̈) − γ h_p

    (h_p is the augmented barrier's ĥ with σ ≡ 0, and f the net force: gravity is in f, not here.)
    """
    cx, cy = ob.center_m
    cvx, cvy = ob.velocity_m_s
    cax, cay = ob.accel_m_s2
    b = ob.radius_m
    bd = ob.radius_rate_m_s
    bdd = ob.radius_accel_m_s2
    rx = px - cx
    ry = py - cy
    rdx = vx - cvx
    rdy = vy - cvy
    g = rx * rx + ry * ry - beta * b * b
    gd = 2.0 * (rx * rdx + ry * rdy) - 2.0 * beta * b * bd
    h = gamma * g + gd
    free = gamma * gd + 2.0 * (rdx * rdx + rdy * rdy) - 2.0 * (rx * cax + ry * cay) - 2.0 * beta * (bd * bd + b * bdd)
    return PositionBarrierRow(2.0 * rx / mass_kg, 2.0 * ry / mass_kg, -free - gamma * h, h, free)
