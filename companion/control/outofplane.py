"""Out-of-plane hold for a 3D vehicle: roll → the roll that brings it back to the plane, yaw → the plane's heading.

Flown as :func:`out_of_plane_rates_axes` (below), which steers the body y-axis and needs no Euler angle: the
Euler form :func:`out_of_plane_rates` is the same law at small angles and is kept as its reference.

The paper's controller flies the vertical plane; on a 3D vehicle the companion also commands the roll and yaw
body rates. With ``lateral`` the offset from the plane along e (right of the plane's +x axis) and small angles,
a roll φ tilts the thrust across the plane, so the lateral acceleration is about g·φ (φ > 0, right wing down,
accelerates toward +e). A PD loop on the offset gives the roll wanted, a proportional loop on the roll gives the
roll rate, and a proportional loop on the yaw error gives the yaw rate:

    φ_des = clip(-(kp·lateral + kd·lateral_rate) / g, ±φ_max)
    p_sp  = clip(k_φ (φ_des - φ), ±rate_max),   r_sp = clip(-k_ψ Δψ, ±rate_max)

The part of the thrust across the plane (t_e, companion/mavlink/frames.py) is lost to the plane: the thrust is
scaled by 1/√(1 - t_e²) (capped) so that the in-plane force is the QP's F. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class OutOfPlaneGains:
    lateral_kp_per_s2: float
    lateral_kd_per_s: float
    max_roll_rad: float
    roll_gain_per_s: float
    yaw_gain_per_s: float
    max_rate_rad_s: float
    max_tilt_compensation: float
    gravity_m_s2: float = 9.81
    # integral action on the lateral offset (LateralHold below); 0: the PD law above, as the bundled vehicle flies
    lateral_ki_per_s3: float = 0.0
    max_integral_roll_rad: float = 0.0  # |ki ∫lateral dt| / g is kept within this roll (anti-windup)
    # "reported": the lateral rate the vehicle reports; "positions": a filtered difference of its positions (an
    # autopilot whose velocity estimate disagrees with its own position for seconds, e.g. PX4 SIH)
    lateral_rate_source: str = "reported"
    lateral_rate_filter_tau_s: float = 0.1


@dataclass(frozen=True)
class OutOfPlaneCommand:
    roll_rate_rad_s: float
    yaw_rate_rad_s: float
    roll_wanted_rad: float


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


def out_of_plane_rates(g: OutOfPlaneGains, lateral_m: float, lateral_rate_m_s: float, roll_rad: float,
                       yaw_error_rad: float) -> OutOfPlaneCommand:
    roll_wanted = _clip(-(g.lateral_kp_per_s2 * lateral_m + g.lateral_kd_per_s * lateral_rate_m_s) / g.gravity_m_s2,
                        g.max_roll_rad)
    p = _clip(g.roll_gain_per_s * (roll_wanted - roll_rad), g.max_rate_rad_s)
    r = _clip(-g.yaw_gain_per_s * yaw_error_rad, g.max_rate_rad_s)
    return OutOfPlaneCommand(p, r, roll_wanted)


def tilt_compensation(thrust_lateral: float, max_factor: float) -> float:
    """1/√(1 - t_e²), at most ``max_factor``: the thrust factor that keeps the in-plane force."""
    c2 = 1.0 - thrust_lateral * thrust_lateral
    if c2 <= 1.0 / (max_factor * max_factor):
        return max_factor
    return 1.0 / math.sqrt(c2)


def out_of_plane_rates_axes(g: OutOfPlaneGains, lateral_m: float, lateral_rate_m_s: float,
                            body_axes: tuple[float, ...]) -> OutOfPlaneCommand:
    """The same hold without Euler angles (no singularity at pitch ±90°, where all three scenarios start).

    In the plane's basis (u, e, down), the body y-axis b_y should be the plane's normal e tilted by the roll
    wanted: b_y* = e cos φ* − t_in sin φ*, with t_in the thrust axis's direction within the plane (at level,
    t_in is up and this is a roll of φ*; pitched 90°, it is a turn about the vertical, which tilts the thrust
    across the plane the same way). The rotation that takes b_y to b_y*, b_y × b_y*, is perpendicular to b_y:
    its body-x part is the roll rate wanted and its body-z part the yaw rate wanted (each with its gain); the
    pitch rate stays the planar controller's. At small angles this is :func:`out_of_plane_rates`.
    """
    bx, by, bz = body_axes[0:3], body_axes[3:6], body_axes[6:9]
    roll_wanted = _clip(-(g.lateral_kp_per_s2 * lateral_m + g.lateral_kd_per_s * lateral_rate_m_s) / g.gravity_m_s2,
                        g.max_roll_rad)
    tu, td = -bz[0], -bz[2]  # thrust axis t = -b_z: its u and down parts (the e part is left out of t_in)
    n = math.hypot(tu, td)
    if n < 1e-9:  # thrust straight across the plane: no in-plane direction to tilt from
        tu, td, n = 0.0, -1.0, 1.0
    c, s_ = math.cos(roll_wanted), math.sin(roll_wanted)
    want = (-s_ * tu / n, c, -s_ * td / n)  # e cos φ* − t_in sin φ*
    err = (by[1] * want[2] - by[2] * want[1], by[2] * want[0] - by[0] * want[2], by[0] * want[1] - by[1] * want[0])
    p = _clip(g.roll_gain_per_s * (err[0] * bx[0] + err[1] * bx[1] + err[2] * bx[2]), g.max_rate_rad_s)
    r = _clip(g.yaw_gain_per_s * (err[0] * bz[0] + err[1] * bz[1] + err[2] * bz[2]), g.max_rate_rad_s)
    return OutOfPlaneCommand(p, r, roll_wanted)


class LateralHold:
    """The lateral offset, its rate and its integral, from one position sample to the next (vehicle time).

    The PD law leaves a steady offset under any steady lateral force it does not know of: an attitude estimate
    biased in roll by δφ holds the vehicle at lateral = -g δφ / kp, a reported lateral velocity biased by δv at
    -kd δv / kp. The integral term ki ∫lateral dt removes it; the hold then reads

        φ_des = clip(-(kp·lateral + kd·lateral_rate + ki·∫lateral dt) / g, ±φ_max)

    with ki ∫lateral dt / g kept within ±max_integral_roll_rad (the integral stops growing there), and
    kd·kp > ki for the third-order loop to be stable. With ``lateral_rate_source = "positions"`` the rate is the
    difference of successive positions, low-passed with ``lateral_rate_filter_tau_s``. Pure: the times are the
    samples' own (time_boot_ms); a sample that is not newer than the last one changes nothing.
    """

    def __init__(self, g: OutOfPlaneGains) -> None:
        if g.lateral_rate_source not in ("reported", "positions"):
            raise ValueError(f"lateral_rate_source = {g.lateral_rate_source!r}: allowed reported, positions")
        self.g = g
        self.integral_m_s = 0.0
        self._t_ms: int | None = None
        self._lat_m = 0.0
        self._rate_m_s = 0.0

    def update(self, time_boot_ms: int, lateral_m: float, reported_rate_m_s: float) -> tuple[float, float]:
        """(lateral rate, integral term as an acceleration ki ∫lateral dt) after this sample."""
        g = self.g
        if self._t_ms is None:
            self._t_ms, self._lat_m = time_boot_ms, lateral_m
            self._rate_m_s = reported_rate_m_s
        elif time_boot_ms > self._t_ms:
            dt = (time_boot_ms - self._t_ms) / 1000.0
            if g.lateral_rate_source == "positions":
                a = dt / (g.lateral_rate_filter_tau_s + dt) if g.lateral_rate_filter_tau_s > 0.0 else 1.0
                self._rate_m_s += a * ((lateral_m - self._lat_m) / dt - self._rate_m_s)
            if g.lateral_ki_per_s3 > 0.0:
                lim = g.max_integral_roll_rad * g.gravity_m_s2 / g.lateral_ki_per_s3
                self.integral_m_s = _clip(self.integral_m_s + lateral_m * dt, lim)
            self._t_ms, self._lat_m = time_boot_ms, lateral_m
        rate = reported_rate_m_s if g.lateral_rate_source == "reported" else self._rate_m_s
        return rate, g.lateral_ki_per_s3 * self.integral_m_s


def out_of_plane_rates_held(g: OutOfPlaneGains, hold: LateralHold, time_boot_ms: int, lateral_m: float,
                            reported_rate_m_s: float, body_axes: tuple[float, ...]) -> OutOfPlaneCommand:
    """:func:`out_of_plane_rates_axes` with the rate and the integral of :class:`LateralHold`: the integral enters
    as an offset of the lateral, lateral + ki ∫lateral dt / kp (kp > 0), or, with kp = 0, not at all."""
    rate, i_acc = hold.update(time_boot_ms, lateral_m, reported_rate_m_s)
    lat = lateral_m + (i_acc / g.lateral_kp_per_s2 if g.lateral_kp_per_s2 > 0.0 else 0.0)
    return out_of_plane_rates_axes(g, lat, rate, body_axes)
