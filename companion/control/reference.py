"""References for the position level: a setpoint, and the scenarios' harmonic curves (analytic derivatives).

Built from the core's spec types (``companion.control.spec``), which the configuration layer fills from a
scenario file.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Union

from companion.control.barrier import ObstacleState
from companion.control.spec import HarmonicAxis, HarmonicMotion, HarmonicReference, ObstacleConfig, SetpointReference


class RefSample(NamedTuple):
    """Desired position, velocity, acceleration (and jerk, for the analytic θ̇_c) at one instant
    (plane frame: x right, y up)."""

    position_m: tuple[float, float]
    velocity_m_s: tuple[float, float]
    accel_m_s2: tuple[float, float]
    jerk_m_s3: tuple[float, float] = (0.0, 0.0)


def _axis(ax: HarmonicAxis, t_s: float) -> tuple[float, float, float]:
    """p = o + A cos(ωt + φ), ṗ = −Aω sin(ωt + φ), p̈ = −Aω² cos(ωt + φ)."""
    return _axis4(ax, t_s)[:3]


def _axis4(ax: HarmonicAxis, t_s: float) -> tuple[float, float, float, float]:
    """(p, ṗ, p̈, p⃛) of p = p0 + A cos(ωt + φ): with c = cos(ωt + φ), s = sin(ωt + φ), ṗ = −Aω s, p̈ = −Aω² c,
    p⃛ = Aω³ s."""
    ph = ax.omega_rad_s * t_s + ax.phase_rad
    c = math.cos(ph)
    s = math.sin(ph)
    a = ax.amplitude_m
    omega = ax.omega_rad_s
    return ax.offset_m + a * c, -a * omega * s, -a * omega * omega * c, a * omega * omega * omega * s


class SetpointRef:
    """Hover at a fixed point: zero velocity and acceleration."""

    def __init__(self, x_m: float, y_m: float) -> None:
        self._sample = RefSample((float(x_m), float(y_m)), (0.0, 0.0), (0.0, 0.0))
        self.is_setpoint = True

    def sample(self, t_s: float) -> RefSample:
        return self._sample


class HarmonicRef:
    """Per axis p(t) = offset + amplitude · cos(ω t + φ), with its analytic derivatives."""

    def __init__(self, motion: HarmonicMotion) -> None:
        self.motion = motion
        self.is_setpoint = False

    def sample(self, t_s: float) -> RefSample:
        x, vx, ax, jx = _axis4(self.motion.x, t_s)
        y, vy, ay, jy = _axis4(self.motion.y, t_s)
        return RefSample((x, y), (vx, vy), (ax, ay), (jx, jy))


Reference = Union[SetpointRef, HarmonicRef]


def reference_from_scenario(ref: SetpointReference | HarmonicReference) -> Reference:
    """A reference from a scenario's ``reference`` (SetpointReference or HarmonicReference)."""
    if isinstance(ref, SetpointReference):
        return SetpointRef(ref.x_m, ref.y_m)
    if isinstance(ref, HarmonicReference):
        return HarmonicRef(ref.motion)
    raise ValueError(f"reference {ref!r}: unknown type (allowed: SetpointReference, HarmonicReference)")


def obstacle_state_from_scenario(ob: ObstacleConfig, t_s: float) -> ObstacleState:
    """The exact state of a scenario obstacle at ``t_s`` (static, or its analytic harmonic motion).

    Perfect information, for the in-process simulator and for tests; the companion in flight gets moving
    obstacles from their MAVLink stream instead.
    """
    b = ob.radius_at(t_s) if getattr(ob, "radius_varies", False) else (float(ob.radius_m), 0.0, 0.0)
    if ob.kind == "static":
        assert ob.center_m is not None
        return ObstacleState(ob.id, (float(ob.center_m[0]), float(ob.center_m[1])), (0.0, 0.0), (0.0, 0.0), *b)
    assert ob.motion is not None
    x, vx, ax = _axis(ob.motion.x, t_s)
    y, vy, ay = _axis(ob.motion.y, t_s)
    return ObstacleState(ob.id, (x, y), (vx, vy), (ax, ay), *b)


class StopRef:
    """A stop from (p0, v0) at time t0, the velocity decaying with time constant τ:
    p(t) = p0 + v0 τ (1 − e^(−(t−t0)/τ)), v(t) = v0 e^(−(t−t0)/τ), a(t) = −v(t)/τ (constant before t0).
    τ = max(min_tau_s, |v0| / max_decel_m_s2): the deceleration asked for never exceeds max_decel_m_s2."""

    def __init__(self, t0_s: float, p0_m: tuple[float, float], v0_m_s: tuple[float, float],
                 max_decel_m_s2: float = 3.0, min_tau_s: float = 0.3) -> None:
        self.t0_s = float(t0_s)
        self.p0 = (float(p0_m[0]), float(p0_m[1]))
        self.v0 = (float(v0_m_s[0]), float(v0_m_s[1]))
        self.tau_s = max(min_tau_s, math.hypot(*self.v0) / max_decel_m_s2)
        self.is_setpoint = False

    def sample(self, t_s: float) -> RefSample:
        dt = max(0.0, t_s - self.t0_s)
        e = math.exp(-dt / self.tau_s)
        k = self.tau_s * (1.0 - e)
        tau = self.tau_s
        return RefSample((self.p0[0] + self.v0[0] * k, self.p0[1] + self.v0[1] * k),
                         (self.v0[0] * e, self.v0[1] * e), (-self.v0[0] * e / tau, -self.v0[1] * e / tau),
                         (self.v0[0] * e / tau**2, self.v0[1] * e / tau**2))
