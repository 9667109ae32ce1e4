"""From the controller's (F, M) to the wire's (normalised thrust, body rates).

Moment → pitch-rate setpoint, by inverting the vehicle's first-order rate loop over one control period.
The vehicle applies ``M(t) = (J/τ)(q_sp − q(t))`` and ``J q̇ = M``, so q relaxes toward q_sp with time
constant τ and the moment integrated over a period dt is ``J (q_sp − q₀)(1 − e^(−dt/τ))``. Asking for that
integral to equal ``M·dt`` gives

    q_sp = q₀ + M·dt / (J (1 − e^(−dt/τ)))

with q the FRD body pitch rate (nose-up positive; q = −θ̇ in the paper's frame) and M the body pitch moment
(nose-up positive; J θ̈ = −M). The vehicle clips M to ±M_max, and the first instant of the period carries
the largest moment, ``(J/τ)(q_sp − q₀)``: above M_max the loop runs clipped (q rising linearly) until it
leaves the clip at t₁ and relaxes exponentially from there. :meth:`RateLoopInverse.mean_moment_nm` models
that; :meth:`RateLoopInverse.pitch_rate_setpoint` inverts it exactly (Newton on the clipped case) so the
mean moment over the period is the QP's M for any |M| < M_max, and the most the loop can give (M_max for
the whole period) at |M| ≥ M_max.

The rate step bound (``max_rate_step_rad_s``, config ``rate_loop.max_rate_step_rad_s``): |q_sp − q₀| is kept
within it. A real autopilot's rate loop is slower and later than the first-order lag the inverse assumes (PX4
SIH: 32 ms of dead time, then 20 ms and 40 ms lags), so the large steps that ask the lag model for M_max (τ
M_max / J = 8 rad/s on SIH) overshoot: finding 5 of docs/sitl-px4.md. With a bound the largest mean moment the
inverse can ask for is :meth:`RateLoopInverse.moment_envelope_nm`, the moment of the bounded step over the
period, and the QP is given that as its M_max (one actuator envelope: the QP never plans with a moment the
inverse cannot ask for).

Thrust: normalised thrust = F · scale (bundled vehicle: scale = 1/F_max), clipped to [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RateLoopInverse:
    inertia_kg_m2: float
    tau_s: float
    period_s: float
    max_moment_nm: float = math.inf
    max_rate_step_rad_s: float = math.inf  # |q_sp − q₀| ≤ this (inf: unbounded, the lag model alone)

    def __post_init__(self) -> None:
        if not self.max_rate_step_rad_s > 0.0:
            raise ValueError(f"max_rate_step_rad_s = {self.max_rate_step_rad_s!r}: must be > 0 (inf: no bound)")

    @property
    def moment_envelope_nm(self) -> float:
        """The largest |mean moment| over the period this inverse can ask for: M_max, or the moment of the
        bounded rate step ``mean_moment_nm(0, max_rate_step_rad_s)`` when that is smaller."""
        if math.isinf(self.max_rate_step_rad_s):
            return self.max_moment_nm
        return min(self.max_moment_nm, self.mean_moment_nm(0.0, self.max_rate_step_rad_s))

    @property
    def gain_rad_s_per_nm(self) -> float:
        """dq_sp/dM = dt / (J (1 − e^(−dt/τ))) while the loop does not clip."""
        return self.period_s / (self.inertia_kg_m2 * (1.0 - math.exp(-self.period_s / self.tau_s)))

    def peak_moment_nm(self, body_pitch_rate_rad_s: float, pitch_rate_sp_rad_s: float) -> float:
        """The moment the vehicle's loop asks for at the start of the period (before its clip)."""
        return self.inertia_kg_m2 / self.tau_s * (pitch_rate_sp_rad_s - body_pitch_rate_rad_s)

    def mean_moment_nm(self, body_pitch_rate_rad_s: float, pitch_rate_sp_rad_s: float) -> float:
        """The moment the vehicle's clipped first-order loop applies on average over one period."""
        J, tau, dt, mmax = self.inertia_kg_m2, self.tau_s, self.period_s, self.max_moment_nm
        e = pitch_rate_sp_rad_s - body_pitch_rate_rad_s
        if abs(J / tau * e) <= mmax:
            return J * e * (1.0 - math.exp(-dt / tau)) / dt
        sign = 1.0 if e > 0.0 else -1.0
        t1 = (abs(e) - tau * mmax / J) * J / mmax  # time to leave the clip
        if t1 >= dt:
            return sign * mmax
        return sign * mmax * (t1 + tau * (1.0 - math.exp(-(dt - t1) / tau))) / dt

    def pitch_rate_setpoint(self, body_pitch_rate_rad_s: float, moment_nm: float) -> float:
        """q_sp such that :meth:`mean_moment_nm` equals ``moment_nm`` (capped at ±M_max), the step q_sp − q₀
        then kept within ±``max_rate_step_rad_s``."""
        q_sp = self._unbounded_setpoint(body_pitch_rate_rad_s, moment_nm)
        step = self.max_rate_step_rad_s
        if q_sp - body_pitch_rate_rad_s > step:
            return body_pitch_rate_rad_s + step
        if q_sp - body_pitch_rate_rad_s < -step:
            return body_pitch_rate_rad_s - step
        return q_sp

    def _unbounded_setpoint(self, body_pitch_rate_rad_s: float, moment_nm: float) -> float:
        J, tau, dt, mmax = self.inertia_kg_m2, self.tau_s, self.period_s, self.max_moment_nm
        e = moment_nm * self.gain_rad_s_per_nm
        if abs(J / tau * e) <= mmax:
            return body_pitch_rate_rad_s + e
        sign = 1.0 if moment_nm > 0.0 else -1.0
        m = min(abs(moment_nm), mmax)
        # clipped until t1 = dt − u, then exponential: u − τ(1 − e^(−u/τ)) = dt (1 − m/M_max) =: c
        c = dt * (1.0 - m / mmax)
        u = dt
        for _ in range(30):
            ex = math.exp(-u / tau)
            f = u - tau * (1.0 - ex) - c
            step = f / (1.0 - ex)
            u -= step
            if u <= 0.0:
                u = 1e-12
            if abs(step) < 1e-15:
                break
        t1 = dt - u
        return body_pitch_rate_rad_s + sign * (tau * mmax / J + t1 * mmax / J)


@dataclass(frozen=True)
class ThrustScale:
    scale_per_n: float

    def normalised(self, thrust_n: float) -> tuple[float, bool]:
        """(thrust in [0, 1], clipped?)."""
        u = thrust_n * self.scale_per_n
        if u < 0.0:
            return 0.0, True
        if u > 1.0:
            return 1.0, True
        return u, False


class ThrustMapper:
    """Newtons ↔ normalised thrust u through F = scale_n · c(u), c(u) = (1 - k) u + k u² (config ``thrust_map``).

    ``scale_n`` is mutable: the hover-thrust estimator corrects it in flight. With k = 0 this is
    :class:`ThrustScale` with scale_per_n = 1 / scale_n.
    """

    def __init__(self, scale_n: float, curve_factor: float = 0.0) -> None:
        if not (scale_n > 0.0 and math.isfinite(scale_n)):
            raise ValueError(f"thrust scale must be positive and finite, got {scale_n}")
        if not 0.0 <= curve_factor <= 1.0:
            raise ValueError(f"thrust curve factor must be in [0, 1], got {curve_factor}")
        self.scale_n = scale_n
        self.curve_factor = curve_factor

    def force_n(self, u: float) -> float:
        k = self.curve_factor
        return self.scale_n * ((1.0 - k) * u + k * u * u)

    def normalised(self, thrust_n: float) -> tuple[float, bool]:
        """(u in [0, 1], clipped?)."""
        c = thrust_n / self.scale_n
        if c < 0.0:
            return 0.0, True
        if c > 1.0:
            return 1.0, True
        k = self.curve_factor
        if k == 0.0:
            return c, False
        return 2.0 * c / ((1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * c)), False
