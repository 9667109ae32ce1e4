"""Frame conversions between MAVLink's NED/FRD and the paper's vertical plane.

The companion's own copy of the contract table (docs/interfaces.md); the bundled vehicle has its own, on
purpose, so that a sign error is not shared by both sides.

    paper x      = LOCAL_POSITION_NED.x           (north, m)
    paper y      = -LOCAL_POSITION_NED.z          (up, m)
    paper ẋ, ẏ   = vx, -vz
    paper θ      = -ATTITUDE.pitch                (θ from +y toward +x; nose down accelerates north)
    paper θ̇      = -ATTITUDE.pitchspeed           (FRD body pitch rate q = -θ̇)
    paper M      = body pitch moment, nose-up positive (J q̇ = M, J θ̈ = -M)
    paper F      = collective thrust along body -z
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.model.angles import wrap_angle_rad


@dataclass(frozen=True)
class PlanarPosition:
    """Position and velocity in the paper's plane (x right = north, y up)."""

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float


@dataclass(frozen=True)
class PlanarAttitude:
    """Attitude in the paper's plane: θ from +y toward +x, and its rate."""

    theta_rad: float
    theta_rate_rad_s: float


def position_from_ned(x_ned_m: float, z_ned_m: float, vx_ned_m_s: float, vz_ned_m_s: float) -> PlanarPosition:
    return PlanarPosition(x_m=x_ned_m, y_m=-z_ned_m, vx_m_s=vx_ned_m_s, vy_m_s=-vz_ned_m_s)


def ned_from_position(x_m: float, y_m: float) -> tuple[float, float]:
    """(north, down) of a planar point."""
    return x_m, -y_m


def attitude_from_frd(pitch_rad: float, pitch_rate_rad_s: float) -> PlanarAttitude:
    return PlanarAttitude(theta_rad=-pitch_rad, theta_rate_rad_s=-pitch_rate_rad_s)


def body_pitch_rate_from_theta_rate(theta_rate_rad_s: float) -> float:
    """FRD body pitch rate q (nose-up positive) of a planar θ̇."""
    return -theta_rate_rad_s


# ---------------------------------------------------------------------------------------------------------
# A 3D vehicle (PX4, ArduPilot, the bundled vehicle's 3D mode): the plane inside NED, and the planar state
# read off a full attitude. The plane's +x axis is u = (cos h, sin h) in (north, east) for a heading h; its
# lateral axis is e = (-sin h, cos h) (right of u), and it lies at ``offset_m`` along e. Euler angles are
# MAVLink's ZYX (yaw ψ, pitch ϑ, roll φ), body FRD; R = Rz(ψ) Ry(ϑ) Rx(φ) takes body to NED.
#
# The thrust axis is t = -R e_z. Its components, with Δ = ψ - h:
#     up       t_up  =  cos ϑ cos φ
#     along u  t_u   = -(sin ϑ cos φ cos Δ + sin φ sin Δ)
#     along e  t_e   =   sin φ cos Δ - sin ϑ cos φ sin Δ
# θ (the paper's tilt of the thrust from +y toward +x, within the plane) = atan2(t_u, t_up); θ̇ is the body
# angular velocity about the plane's normal: θ̇ = -(R ω)·e = -(cos ϑ sin Δ p + (sin ϑ sin φ sin Δ + cos φ cos Δ) q
# + (sin ϑ cos φ sin Δ - sin φ cos Δ) r). With φ = Δ = 0 these are θ = -ϑ and θ̇ = -q, the planar table above.


@dataclass(frozen=True)
class Plane:
    heading_rad: float = 0.0
    offset_m: float = 0.0

    @property
    def axes(self) -> tuple[float, float]:
        return math.cos(self.heading_rad), math.sin(self.heading_rad)


@dataclass(frozen=True)
class PlaneState3D:
    """What a 3D sample gives in the plane's terms."""

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    lateral_m: float
    lateral_rate_m_s: float


def plane_position_from_ned(plane: Plane, north_m: float, east_m: float, down_m: float, vn_m_s: float,
                            ve_m_s: float, vd_m_s: float) -> PlaneState3D:
    c, s = plane.axes
    return PlaneState3D(
        x_m=north_m * c + east_m * s,
        y_m=-down_m,
        vx_m_s=vn_m_s * c + ve_m_s * s,
        vy_m_s=-vd_m_s,
        lateral_m=-north_m * s + east_m * c - plane.offset_m,
        lateral_rate_m_s=-vn_m_s * s + ve_m_s * c,
    )


@dataclass(frozen=True)
class PlaneAttitude3D:
    theta_rad: float
    theta_rate_rad_s: float
    roll_rad: float
    yaw_error_rad: float
    thrust_up: float
    thrust_along: float
    thrust_lateral: float
    # the body axes x, y, z in the plane's basis (u, e, down): R(roll, pitch, yaw - h) column by column; exact at
    # pitch ±90° too, where roll and yaw are not separately defined but R is
    body_axes: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def plane_attitude_from_euler(plane: Plane, roll_rad: float, pitch_rad: float, yaw_rad: float,
                              roll_rate_rad_s: float, pitch_rate_rad_s: float, yaw_rate_rad_s: float) -> PlaneAttitude3D:
    d = wrap_angle_rad(yaw_rad - plane.heading_rad)
    sf, cf = math.sin(roll_rad), math.cos(roll_rad)
    st, ct = math.sin(pitch_rad), math.cos(pitch_rad)
    sd, cd = math.sin(d), math.cos(d)
    t_up = ct * cf
    t_u = -(st * cf * cd + sf * sd)
    t_e = sf * cd - st * cf * sd
    theta_rate = -(ct * sd * roll_rate_rad_s + (st * sf * sd + cf * cd) * pitch_rate_rad_s
                   + (st * cf * sd - sf * cd) * yaw_rate_rad_s)
    axes = (cd * ct, sd * ct, -st,
            cd * st * sf - sd * cf, sd * st * sf + cd * cf, ct * sf,
            cd * st * cf + sd * sf, sd * st * cf - cd * sf, ct * cf)
    return PlaneAttitude3D(math.atan2(t_u, t_up), theta_rate, roll_rad, d, t_up, t_u, t_e, axes)
