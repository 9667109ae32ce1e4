"""Planar quadrotor dynamics and an RK4 step.

State ``X = [x_m, y_m, theta_rad, vx_m_s, vy_m_s, theta_rate_rad_s]`` (the paper's frame: x right, y up,
θ measured from +y toward +x), input ``u = [thrust_n, moment_nm]``::

    m ẍ = F sinθ,   m ÿ = F cosθ − m g,   J θ̈ = −M      (positive M decreases θ)

The dynamics do not clip the input: limits belong to the controller (and to the actuator model of a
vehicle). Two flavours: ``f``/``rk4_step`` on numpy arrays (shape (6,)), and ``f_tuple``/``rk4_step_tuple``
on plain float tuples for the simulator's and the EKF's inner loops (same formulas, no array allocation).

The Jacobian A = ∂f/∂X (:func:`jacobian`) is the kinematic identity (ẋ, ẏ, θ̇ from the velocities) plus two
state-dependent entries, ∂ẍ/∂θ = (F/m) cosθ and ∂ÿ/∂θ = −(F/m) sinθ (:func:`tilt_partials`); the moment
does not depend on the state, so A depends only on θ and F.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from companion.model.params import ModelParams

State6 = tuple[float, float, float, float, float, float]

STATE_NAMES = ("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s")


def f_tuple(x: Sequence[float], thrust_n: float, moment_nm: float, params: ModelParams) -> State6:
    """Ẋ for state ``x`` (6 floats) under input (F, M)."""
    th = x[2]
    a = thrust_n / params.mass_kg
    return (
        x[3],
        x[4],
        x[5],
        a * math.sin(th),
        a * math.cos(th) - params.gravity_m_s2,
        -moment_nm / params.inertia_kg_m2,
    )


def f(x: np.ndarray, u: np.ndarray, params: ModelParams) -> np.ndarray:
    """Ẋ = f(X, u): ``x`` shape (6,), ``u`` shape (2,) = (F, M); returns shape (6,)."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape != (6,) or u.shape != (2,):
        raise ValueError(f"f(x, u): expected shapes (6,) and (2,), got {x.shape} and {u.shape}")
    return np.array(f_tuple(x, float(u[0]), float(u[1]), params))


def tilt_partials(theta_rad: float, thrust_n: float, params: ModelParams) -> tuple[float, float]:
    """(∂ẍ/∂θ, ∂ÿ/∂θ) = ((F/m) cosθ, −(F/m) sinθ): the only entries of ∂f/∂X that depend on the state."""
    a = thrust_n / params.mass_kg
    return a * math.cos(theta_rad), -a * math.sin(theta_rad)


def jacobian(x: Sequence[float], thrust_n: float, params: ModelParams) -> np.ndarray:
    """A = ∂f/∂X at state ``x`` under thrust ``thrust_n``: shape (6, 6); rows are Ẋ's components, columns X's."""
    if len(x) != 6:
        raise ValueError(f"jacobian(x, F): expected 6 state components, got {len(x)}")
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 2], A[4, 2] = tilt_partials(float(x[2]), thrust_n, params)
    return A


def rk4_step_tuple(x: Sequence[float], thrust_n: float, moment_nm: float, dt_s: float, params: ModelParams) -> State6:
    """One classical RK4 step of length ``dt_s`` with the input held constant (zero-order hold)."""
    k1 = f_tuple(x, thrust_n, moment_nm, params)
    h2 = 0.5 * dt_s
    x2 = tuple(x[i] + h2 * k1[i] for i in range(6))
    k2 = f_tuple(x2, thrust_n, moment_nm, params)
    x3 = tuple(x[i] + h2 * k2[i] for i in range(6))
    k3 = f_tuple(x3, thrust_n, moment_nm, params)
    x4 = tuple(x[i] + dt_s * k3[i] for i in range(6))
    k4 = f_tuple(x4, thrust_n, moment_nm, params)
    s = dt_s / 6.0
    return tuple(x[i] + s * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(6))  # type: ignore[return-value]


def rk4_step(x: np.ndarray, u: np.ndarray, dt_s: float, params: ModelParams) -> np.ndarray:
    """RK4 step on arrays: ``x`` (6,), ``u`` (2,) held over ``dt_s``; returns a new (6,) array."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.shape != (6,) or u.shape != (2,):
        raise ValueError(f"rk4_step: expected shapes (6,) and (2,), got {x.shape} and {u.shape}")
    return np.array(rk4_step_tuple(tuple(x.tolist()), float(u[0]), float(u[1]), dt_s, params))
