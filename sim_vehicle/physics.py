"""The planar rigid body with its rate loop, integrated with RK4 on plain floats (no numpy in the hot path).

State ``(x, y, theta, vx, vy, theta_rate)`` in the paper's frame (x right/north, y up, theta from +y toward
+x). Inputs over a step: thrust F (N, along body -z, clipped to [0, F_max]), a body pitch-rate setpoint
q_sp (rad/s, FRD: nose-up positive) and an external force (fx, fy) (wind, N).

    m ẍ = F sinθ + fx,   m ÿ = F cosθ + fy − m g,   J θ̈ = −M
    M = clip((J_nom / τ)(q_sp − q), ±M_max),   q = −θ̇   (body pitch rate, nose-up positive)

The rate loop is evaluated inside the derivative, so it is continuous on the physics grid. Its gain uses
the nominal inertia (the autopilot is tuned for it); the dynamics use the true one (mismatch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.config import VehicleConfig


@dataclass(frozen=True)
class PlantParams:
    mass_kg: float
    inertia_kg_m2: float
    gravity_m_s2: float
    thrust_max_n: float  # the true plant's maximum (nominal F_max times thrust_scale)
    moment_max_nm: float
    rate_gain_nm_s: float  # J_nominal / tau

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> "PlantParams":
        a, mm = cfg.airframe, cfg.mismatch
        return cls(
            mass_kg=a.mass_kg * mm.mass_scale,
            inertia_kg_m2=a.inertia_kg_m2 * mm.inertia_scale,
            gravity_m_s2=a.gravity_m_s2,
            thrust_max_n=a.thrust_max_n * mm.thrust_scale,
            moment_max_nm=a.moment_max_nm,
            rate_gain_nm_s=a.inertia_kg_m2 / a.rate_loop_tau_s,
        )


def rate_loop_moment(p: PlantParams, q_sp_rad_s: float, theta_rate_rad_s: float) -> float:
    """M = clip((J/τ)(q_sp − q), ±M_max) with q = −θ̇ (nose-up positive)."""
    m = p.rate_gain_nm_s * (q_sp_rad_s + theta_rate_rad_s)
    mmax = p.moment_max_nm
    return mmax if m > mmax else (-mmax if m < -mmax else m)


def derivative(
    p: PlantParams, s: tuple[float, ...], thrust_n: float, q_sp_rad_s: float, fx_n: float, fy_n: float,
    motors_on: bool = True,
) -> tuple[float, float, float, float, float, float]:
    """Ẋ for the state s; F is used as given (clip it first). Reference implementation for tests."""
    _, _, th, vx, vy, w = s
    if motors_on:
        mom = rate_loop_moment(p, q_sp_rad_s, w)
        f = thrust_n
    else:
        mom = 0.0
        f = 0.0
    m = p.mass_kg
    return (vx, vy, w, (f * math.sin(th) + fx_n) / m, (f * math.cos(th) + fy_n) / m - p.gravity_m_s2,
            -mom / p.inertia_kg_m2)


class Plant:
    """Holds the true state and integrates it; ``ground_y_m`` (None: no ground) is a hard floor."""

    def __init__(self, params: PlantParams, state: tuple[float, ...], ground_y_m: float | None = None,
                 ground_impact_speed_m_s: float = 1.0) -> None:
        self.p = params
        self.x, self.y, self.theta, self.vx, self.vy, self.w = (float(v) for v in state)
        self.ground_y_m = ground_y_m
        self.ground_impact_speed_m_s = ground_impact_speed_m_s
        self.on_ground = ground_y_m is not None and self.y <= ground_y_m
        self.ground_impacts = 0
        self.max_impact_speed_m_s = 0.0

    @property
    def state(self) -> tuple[float, float, float, float, float, float]:
        return (self.x, self.y, self.theta, self.vx, self.vy, self.w)

    def clip_thrust(self, thrust_n: float) -> float:
        fmax = self.p.thrust_max_n
        return fmax if thrust_n > fmax else (0.0 if thrust_n < 0.0 else thrust_n)

    # Long (about 75 lines) on purpose: the vehicle's per-period RK4, its four stages unrolled on floats (the
    # hot path of every lockstep flight); one stage is the same formula four times.
    def step(self, dt_s: float, thrust_n: float, q_sp_rad_s: float, fx_n: float = 0.0, fy_n: float = 0.0,
             motors_on: bool = True) -> None:
        """One RK4 step of dt_s. Thrust is clipped to [0, F_max]; motors off means F = 0 and M = 0."""
        p = self.p
        sin, cos = math.sin, math.cos
        m, inv_j, g = p.mass_kg, 1.0 / p.inertia_kg_m2, p.gravity_m_s2
        kr, mmax = p.rate_gain_nm_s, p.moment_max_nm
        if motors_on:
            f = self.clip_thrust(thrust_n)
        else:
            f, kr = 0.0, 0.0
        inv_m = 1.0 / m
        th0, vx0, vy0, w0 = self.theta, self.vx, self.vy, self.w
        h2 = 0.5 * dt_s

        # k1
        mo = kr * (q_sp_rad_s + w0)
        mo = mmax if mo > mmax else (-mmax if mo < -mmax else mo)
        a1x = (f * sin(th0) + fx_n) * inv_m
        a1y = (f * cos(th0) + fy_n) * inv_m - g
        a1w = -mo * inv_j
        # k2 at the midpoint with k1
        th = th0 + h2 * w0
        vx2, vy2, w2 = vx0 + h2 * a1x, vy0 + h2 * a1y, w0 + h2 * a1w
        mo = kr * (q_sp_rad_s + w2)
        mo = mmax if mo > mmax else (-mmax if mo < -mmax else mo)
        a2x = (f * sin(th) + fx_n) * inv_m
        a2y = (f * cos(th) + fy_n) * inv_m - g
        a2w = -mo * inv_j
        # k3 at the midpoint with k2
        th = th0 + h2 * w2
        vx3, vy3, w3 = vx0 + h2 * a2x, vy0 + h2 * a2y, w0 + h2 * a2w
        mo = kr * (q_sp_rad_s + w3)
        mo = mmax if mo > mmax else (-mmax if mo < -mmax else mo)
        a3x = (f * sin(th) + fx_n) * inv_m
        a3y = (f * cos(th) + fy_n) * inv_m - g
        a3w = -mo * inv_j
        # k4 at the end with k3
        th = th0 + dt_s * w3
        vx4, vy4, w4 = vx0 + dt_s * a3x, vy0 + dt_s * a3y, w0 + dt_s * a3w
        mo = kr * (q_sp_rad_s + w4)
        mo = mmax if mo > mmax else (-mmax if mo < -mmax else mo)
        a4x = (f * sin(th) + fx_n) * inv_m
        a4y = (f * cos(th) + fy_n) * inv_m - g
        a4w = -mo * inv_j

        s6 = dt_s / 6.0
        self.x += s6 * (vx0 + 2.0 * vx2 + 2.0 * vx3 + vx4)
        self.y += s6 * (vy0 + 2.0 * vy2 + 2.0 * vy3 + vy4)
        self.theta = th0 + s6 * (w0 + 2.0 * w2 + 2.0 * w3 + w4)
        self.vx = vx0 + s6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        self.vy = vy0 + s6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        self.w = w0 + s6 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w)
        # keep theta in (-pi, pi]
        if self.theta > math.pi:
            self.theta -= 2.0 * math.pi
        elif self.theta <= -math.pi:
            self.theta += 2.0 * math.pi

        gy = self.ground_y_m
        if gy is not None:
            if self.y <= gy:
                if not self.on_ground:
                    impact = -self.vy if self.vy < 0.0 else 0.0
                    if impact > self.max_impact_speed_m_s:
                        self.max_impact_speed_m_s = impact
                    if impact > self.ground_impact_speed_m_s:
                        self.ground_impacts += 1
                self.on_ground = True
                self.y = gy
                if self.vy < 0.0:
                    self.vy = 0.0
                self.vx = 0.0  # no sliding on the ground
            elif self.on_ground and self.y > gy:
                self.on_ground = False

    def moment_nm(self, q_sp_rad_s: float, motors_on: bool = True) -> float:
        """The rate loop's moment at the current state (what the truth log records)."""
        return rate_loop_moment(self.p, q_sp_rad_s, self.w) if motors_on else 0.0
