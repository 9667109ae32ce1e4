"""Online thrust-scale (hover-thrust) estimate: a scalar Kalman filter on the vertical acceleration.

The thrust map (config ``thrust_map``) is F = s·c(u) with c(u) = (1 - k) u + k u² and u the normalised thrust sent.
A real vehicle's hover thrust is only roughly known (battery, payload), so s is estimated in flight. Over a window of
vehicle time [t₀, t₁] the vertical velocity changes by

    m (v_up(t₁) - v_up(t₀) + g (t₁ - t₀)) + k ∫ v_up dt = s · Σ c(u_k) t_up,k Δt_k      (+ unmodelled forces)

with k the vehicle's linear drag coefficient (``drag_n_per_m_s``; 0 unless configured), t_up the thrust axis's
vertical component (cos pitch cos roll) and u_k the command flown over period k (the trapezoid of t_up at its
ends). That is linear in s: z = H s, with z from the measured vertical velocities (raw
LOCAL_POSITION_NED, independent of the planar EKF that uses the thrust map) and H from the commands sent. The
noise of z is m²(2σ_v² + (σ_a Δt)²). The hover thrust is then u_h with c(u_h) = m g / s. Windows whose
normalised innovation exceeds ``gate_chi2`` are rejected and counted. Pure: fed by the runtime, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def thrust_curve(u: float, k: float) -> float:
    return (1.0 - k) * u + k * u * u


def thrust_curve_inverse(c: float, k: float) -> float:
    """u with c(u) = c, for c in [0, 1] (the stable root of k u² + (1 - k) u - c = 0)."""
    if c <= 0.0:
        return 0.0
    return 2.0 * c / ((1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * c))


@dataclass(frozen=True)
class HoverEstimatorConfig:
    mass_kg: float
    gravity_m_s2: float
    curve_factor: float
    initial_scale_n: float
    initial_sigma_fraction: float = 0.3
    process_noise_fraction_per_sqrt_s: float = 0.01
    velocity_sigma_m_s: float = 0.02
    accel_noise_m_s2: float = 0.5
    window_s: float = 0.1
    gate_chi2: float = 10.8
    # the motors' first-order lag (PX4 SIH: SIH_T_TAU 0.05 s): the thrust flown is c(u) s filtered with this
    # time constant, not c(u) s itself (during a take-off-like step the difference biases the estimate).
    # 0 (the default): no lag, today's model.
    motor_tau_s: float = 0.0
    # linear drag the vehicle feels, D = -k v (PX4 SIH: SIH_KDV 1 N/(m/s)): its vertical part, k ∫ v_up dt over
    # the window, is added back to z; unmodelled, a 2 m/s climb (2 N of drag) reads as a 20 % smaller thrust
    # scale. 0 (the default): none, today's model.
    drag_n_per_m_s: float = 0.0


class HoverThrustEstimator:
    def __init__(self, cfg: HoverEstimatorConfig) -> None:
        self.cfg = cfg
        self.scale_n = cfg.initial_scale_n
        self.var_n2 = (cfg.initial_sigma_fraction * cfg.initial_scale_n) ** 2
        self.updates = 0
        self.gated = 0
        self._t0_s: float | None = None
        self._v0: float = 0.0
        self._h = 0.0
        self._prev: tuple[float, float, float, float] | None = None  # (t_s, c(u) flown from t on, t_up, v_up at t)
        self._v_int = 0.0  # ∫ v_up dt over the open window (trapezoid; the drag's impulse is k times it)
        self._c_lag: float | None = None  # the motors' lagged c at the last sample (motor_tau_s > 0)

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust that holds hover by the current estimate."""
        c = self.cfg.mass_kg * self.cfg.gravity_m_s2 / self.scale_n
        return thrust_curve_inverse(min(c, 1.0), self.cfg.curve_factor)

    @property
    def sigma_fraction(self) -> float:
        return math.sqrt(self.var_n2) / self.scale_n

    def restart(self) -> None:
        """Forget the open window (a gap, or the vehicle not flying our commands)."""
        self._t0_s = None
        self._prev = None
        self._h = 0.0
        self._v_int = 0.0
        self._c_lag = None

    def add(self, t_s: float, v_up_m_s: float, thrust_up: float, command: float) -> bool:
        """One period's sample: the measured vertical velocity and thrust axis at vehicle time t, and the
        normalised command flown from t on. Returns True when a window was closed and used."""
        c = self.cfg
        cu = thrust_curve(min(max(command, 0.0), 1.0), c.curve_factor)
        used = False
        prev = self._prev
        if prev is not None and t_s > prev[0]:
            dt = t_s - prev[0]
            if dt > 4.0 * c.window_s:  # a gap: the window does not describe one flight segment
                self.restart()
            else:
                self._h += self._flown(prev[1], dt) * 0.5 * (prev[2] + thrust_up) * dt
                self._v_int += 0.5 * (prev[3] + v_up_m_s) * dt
                span = t_s - (self._t0_s if self._t0_s is not None else t_s)
                if self._t0_s is not None and span >= c.window_s:
                    used = self._update(v_up_m_s - self._v0 + c.gravity_m_s2 * span, span)
                    self._t0_s, self._v0, self._h, self._v_int = t_s, v_up_m_s, 0.0, 0.0
        elif prev is not None:
            return False  # old or duplicate sample
        if self._t0_s is None:
            self._t0_s, self._v0, self._h, self._v_int = t_s, v_up_m_s, 0.0, 0.0
        self._prev = (t_s, cu, thrust_up, v_up_m_s)
        return used

    def _flown(self, c_cmd: float, dt: float) -> float:
        """The mean c flown over an interval dt with c_cmd commanded: c_cmd without motor lag; with lag τ the
        first-order response from the lagged value c₀, mean = c_cmd + (c₀ − c_cmd) τ (1 − e^(−dt/τ)) / dt.
        The lag state follows the command at every sample, used or not."""
        tau = self.cfg.motor_tau_s
        if tau <= 0.0:
            return c_cmd
        c0 = c_cmd if self._c_lag is None else self._c_lag
        decay = math.exp(-dt / tau)
        self._c_lag = c_cmd + (c0 - c_cmd) * decay
        return c_cmd + (c0 - c_cmd) * tau * (1.0 - decay) / dt

    def _update(self, dv_plus_g_t: float, span_s: float) -> bool:
        c = self.cfg
        m = c.mass_kg
        z = m * dv_plus_g_t + c.drag_n_per_m_s * self._v_int
        H = self._h
        if H <= 1e-9:
            return False
        self.var_n2 += (c.process_noise_fraction_per_sqrt_s * self.scale_n) ** 2 * span_s
        R = m * m * (2.0 * c.velocity_sigma_m_s ** 2 + (c.accel_noise_m_s2 * span_s) ** 2)
        nu = z - H * self.scale_n
        S = H * H * self.var_n2 + R
        if nu * nu / S > c.gate_chi2:
            self.gated += 1
            return False
        K = self.var_n2 * H / S
        self.scale_n += K * nu
        self.var_n2 *= (1.0 - K * H)
        self.updates += 1
        return True
