"""The vehicle's own frame conversions between the paper's plane and MAVLink NED/FRD.

Kept separate from the companion's on purpose (a shared module would hide a sign error common to both).

| paper | MAVLink |
|---|---|
| x (right) | LOCAL_POSITION_NED.x (north) |
| y (up) | −LOCAL_POSITION_NED.z |
| ẋ, ẏ | vx, −vz |
| θ (thrust tilted toward +x) | −ATTITUDE.pitch (nose-up positive) |
| θ̇ | −ATTITUDE.pitchspeed |
"""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


def wrap_angle_rad(a: float) -> float:
    """``a`` (rad) wrapped to (−π, π]: π stays π, −π becomes π; the result minus ``a`` is a whole multiple of
    2π. The companion's ``companion/model/angles.py`` has the same convention (the vehicle never imports it)."""
    w = math.fmod(a + math.pi, _TWO_PI)
    if w <= 0.0:
        w += _TWO_PI
    return w - math.pi


def position_to_ned(x_m: float, y_m: float) -> tuple[float, float, float]:
    """(north, east, down) of a point of the plane (x, y)."""
    return (x_m, 0.0, -y_m)


def velocity_to_ned(vx_m_s: float, vy_m_s: float) -> tuple[float, float, float]:
    return (vx_m_s, 0.0, -vy_m_s)


def theta_to_pitch(theta_rad: float) -> float:
    """FRD pitch (nose-up positive) of the paper's θ, wrapped to (−π, π]."""
    p = -theta_rad
    if p > math.pi:
        p -= 2.0 * math.pi
    elif p <= -math.pi:
        p += 2.0 * math.pi
    return p


def theta_rate_to_pitchspeed(theta_rate_rad_s: float) -> float:
    return -theta_rate_rad_s


def pitch_rate_to_theta_rate(pitch_rate_rad_s: float) -> float:
    """Body pitch rate setpoint q (FRD) → the θ̇ it asks for."""
    return -pitch_rate_rad_s


def pitch_quaternion(pitch_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by pitch about the body y axis (roll = yaw = 0), Hamilton, NED→FRD."""
    h = 0.5 * pitch_rad
    return (math.cos(h), 0.0, math.sin(h), 0.0)
