"""The 3D vehicle: a 6-DOF rigid body with per-axis body-rate loops, integrated with RK4 on plain floats.

State: position and velocity in NED (m, m/s), the attitude quaternion (w, x, y, z) rotating body (FRD)
vectors into NED (Hamilton), body rates ω = (p, q, r) (rad/s, FRD). Inputs over a step: thrust F (N, along
body −z; the thrust map is :func:`thrust_from_command`), body-rate setpoints and an external force in NED.

    m v̇ = −F R(q) e_z + f_ext + m g e_down
    J ω̇ = M − ω × J ω,   M_i = clip((J_nom_i / τ_i)(ω_sp_i − ω_i), ±M_max_i)   (inside the derivative)
    q̇ = ½ q ⊗ (0, ω)

J = diag(J_roll, J_pitch, J_yaw) is the true inertia (nominal times ``mismatch.inertia_scale``); the rate
loops' gains use the nominal one (the autopilot is tuned for it). Pitch uses ``vehicle.inertia_kg_m2``,
``rate_loop_tau_s`` and ``moment_max_nm``, so a pure pitch flight is the planar vehicle's.

Attitude in the RK4 step: each step writes the attitude as q = q0 ⊗ exp(φ) around the step's start q0 and
integrates the rotation vector φ (φ(0) = 0) with the other states, φ̇ = ω + ½ φ × ω + (1/12) φ × (φ × ω)
(the inverse right Jacobian of SO(3), to the order that matters for |φ| ≤ |ω| dt); then q1 = q0 ⊗ exp(φ(dt)),
renormalised. This is ordinary RK4 in local coordinates (Munthe-Kaas RK4): fourth order like RK4 on the
quaternion, and exact for a rotation about one fixed axis, so that a pure pitch flight reproduces the planar
vehicle's RK4 on θ to rounding (tests/test_sim3d_physics.py).

The plane ↔ NED mapping (``plane`` in config/vehicle.yaml): u = (cos h, sin h), e = (−sin h, cos h) in
(north, east); (north, east) = x u + (offset + lateral) e, down = −y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_vehicle.config import PlaneConfig, VehicleConfig
from sim_vehicle.frames import wrap_angle_rad


@dataclass(frozen=True)
class Plant3DParams:
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # true (roll, pitch, yaw)
    gravity_m_s2: float
    thrust_max_n: float  # the true plant's maximum (nominal F_max times thrust_scale)
    thrust_curve_factor: float  # k: F = F_max ((1 − k) u + k u²)
    moment_max_nm: tuple[float, float, float]
    rate_gain_nm_s: tuple[float, float, float]  # J_nominal_i / tau_i

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> "Plant3DParams":
        a, mm, d3 = cfg.airframe, cfg.mismatch, cfg.dynamics_3d
        j_nom = (d3.roll_inertia_kg_m2, a.inertia_kg_m2, d3.yaw_inertia_kg_m2)
        taus = (d3.roll_rate_tau_s, a.rate_loop_tau_s, d3.yaw_rate_tau_s)
        return cls(
            mass_kg=a.mass_kg * mm.mass_scale,
            inertia_kg_m2=tuple(j * mm.inertia_scale for j in j_nom),  # type: ignore[arg-type]
            gravity_m_s2=a.gravity_m_s2,
            thrust_max_n=a.thrust_max_n * mm.thrust_scale,
            thrust_curve_factor=d3.thrust_curve_factor,
            moment_max_nm=(d3.roll_moment_max_nm, a.moment_max_nm, d3.yaw_moment_max_nm),
            rate_gain_nm_s=tuple(j / t for j, t in zip(j_nom, taus)),  # type: ignore[arg-type]
        )


def thrust_from_command(u: float, thrust_max_n: float, k: float) -> float:
    """F = F_max ((1 − k) u + k u²) for the command u clipped to [0, 1] (PX4's THR_MDL_FAC form)."""
    u = 1.0 if u > 1.0 else (0.0 if u < 0.0 else u)
    return thrust_max_n * ((1.0 - k) * u + k * u * u)


def command_for_thrust(f_n: float, thrust_max_n: float, k: float) -> float:
    """The inverse of :func:`thrust_from_command` (clipped to [0, 1])."""
    r = min(max(f_n / thrust_max_n, 0.0), 1.0)
    if k <= 1e-12:
        return r
    return (-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * r)) / (2.0 * k)


# ------------------------------------------------------------------------------------ quaternion helpers
def quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_exp(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """The unit quaternion of the rotation vector v (angle |v| about v / |v|)."""
    a2 = vx * vx + vy * vy + vz * vz
    if a2 < 1e-2:  # series of cos(a/2) and sin(a/2)/a: the next terms are below 1e-19 for |a| < 0.1
        c = 1.0 + a2 * (-1.0 / 8.0 + a2 * (1.0 / 384.0 + a2 * (-1.0 / 46080.0 + a2 / 10321920.0)))
        s = 0.5 + a2 * (-1.0 / 48.0 + a2 * (1.0 / 3840.0 + a2 * (-1.0 / 645120.0 + a2 / 185794560.0)))
    else:
        a = math.sqrt(a2)
        c = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return (c, s * vx, s * vy, s * vz)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Body → NED quaternion of ZYX Euler angles (yaw about down, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q: tuple[float, ...]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) ZYX of a body → NED quaternion."""
    w, x, y, z = q
    sp = 2.0 * (w * y - z * x)
    if abs(sp) >= 1.0 - 1e-12:
        # gimbal lock (nose straight up or down): only yaw − roll is defined; report roll 0 (not ±π from the
        # sign of a rounding error in atan2(0, ±0))
        pitch = math.copysign(0.5 * math.pi, sp)
        return 0.0, pitch, wrap_angle_rad(2.0 * math.atan2(z, w))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotate(q: tuple[float, ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """R(q) v: a body vector in NED."""
    w, x, y, z = q
    vx, vy, vz = v
    return ((1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
            2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
            2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz)



class PlaneFrame:
    """The scenario's plane in NED: u (its +x), e (lateral, right of u), offset along e."""

    def __init__(self, plane: PlaneConfig, use_offset: bool = True) -> None:
        self.heading_rad = plane.heading_rad
        self.offset_m = plane.offset_m if use_offset else 0.0
        h = plane.heading_rad
        if h == 0.0:
            self.un, self.ue = 1.0, 0.0
        else:
            self.un, self.ue = math.cos(h), math.sin(h)
        self.en, self.ee = -self.ue, self.un

    def to_ned(self, x_m: float, y_m: float, lateral_m: float = 0.0) -> tuple[float, float, float]:
        s = self.offset_m + lateral_m
        return (x_m * self.un + s * self.en, x_m * self.ue + s * self.ee, -y_m)

    def velocity_to_ned(self, vx: float, vy: float, v_lateral: float = 0.0) -> tuple[float, float, float]:
        return (vx * self.un + v_lateral * self.en, vx * self.ue + v_lateral * self.ee, -vy)

    def from_ned(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """(x, y, lateral) of a NED point."""
        return (n * self.un + e * self.ue, -d, n * self.en + e * self.ee - self.offset_m)


# ------------------------------------------------------------------------------------ the plant
class Plant3D:
    """Holds the true 3D state and integrates it; ``ground_y_m`` (None: no ground) is a floor at down = −y."""

    def __init__(self, params: Plant3DParams, position_ned: tuple[float, float, float],
                 velocity_ned: tuple[float, float, float], quaternion: tuple[float, float, float, float],
                 body_rates: tuple[float, float, float], ground_y_m: float | None = None,
                 ground_impact_speed_m_s: float = 1.0) -> None:
        self.p = params
        self.n, self.e, self.d = (float(v) for v in position_ned)
        self.vn, self.ve, self.vd = (float(v) for v in velocity_ned)
        qn = math.sqrt(sum(c * c for c in quaternion))
        self.q = tuple(float(c) / qn for c in quaternion)
        self.wx, self.wy, self.wz = (float(v) for v in body_rates)
        self.ground_y_m = ground_y_m
        self.ground_impact_speed_m_s = ground_impact_speed_m_s
        self.on_ground = ground_y_m is not None and -self.d <= ground_y_m
        self.ground_impacts = 0
        self.max_impact_speed_m_s = 0.0

    @property
    def rates(self) -> tuple[float, float, float]:
        return (self.wx, self.wy, self.wz)

    def euler(self) -> tuple[float, float, float]:
        return euler_from_quat(self.q)

    def clip_thrust(self, thrust_n: float) -> float:
        fmax = self.p.thrust_max_n
        return fmax if thrust_n > fmax else (0.0 if thrust_n < 0.0 else thrust_n)

    def moments_nm(self, sp: tuple[float, float, float], motors_on: bool = True) -> tuple[float, float, float]:
        """The rate loops' moments at the current state (what the truth log records)."""
        if not motors_on:
            return (0.0, 0.0, 0.0)
        out = []
        for k, mmax, s, w in zip(self.p.rate_gain_nm_s, self.p.moment_max_nm, sp, self.rates):
            m = k * (s - w)
            out.append(mmax if m > mmax else (-mmax if m < -mmax else m))
        return (out[0], out[1], out[2])

    def derivative(self, q0: tuple[float, ...], y: tuple[float, ...], thrust_n: float,
                   sp: tuple[float, float, float], f_ext: tuple[float, float, float], motors_on: bool) -> tuple:
        """ẏ for y = (vn, ve, vd, φx, φy, φz, p, q, r) with the attitude q0 ⊗ exp(φ). Positions' rates are
        the velocities (not repeated). Reference for tests too."""
        p = self.p
        vn, ve, vd, fx, fy, fz, wx, wy, wz = y
        w, x, yy, z = quat_mul(q0, quat_exp(fx, fy, fz))
        if motors_on:
            kx, ky, kz = p.rate_gain_nm_s
            mx, my, mz = p.moment_max_nm
            m1 = kx * (sp[0] - wx)
            m1 = mx if m1 > mx else (-mx if m1 < -mx else m1)
            m2 = ky * (sp[1] - wy)
            m2 = my if m2 > my else (-my if m2 < -my else m2)
            m3 = kz * (sp[2] - wz)
            m3 = mz if m3 > mz else (-mz if m3 < -mz else m3)
            f = thrust_n
        else:
            m1 = m2 = m3 = f = 0.0
        jx, jy, jz = p.inertia_kg_m2
        # J ω̇ = M − ω × (J ω)
        hx, hy, hz = jx * wx, jy * wy, jz * wz
        dwx = (m1 - (wy * hz - wz * hy)) / jx
        dwy = (m2 - (wz * hx - wx * hz)) / jy
        dwz = (m3 - (wx * hy - wy * hx)) / jz
        # thrust along body −z: −F R e_z
        inv_m = 1.0 / p.mass_kg
        an = (-f * 2.0 * (x * z + w * yy) + f_ext[0]) * inv_m
        ae = (-f * 2.0 * (yy * z - w * x) + f_ext[1]) * inv_m
        ad = (-f * (1.0 - 2.0 * (x * x + yy * yy)) + f_ext[2]) * inv_m + p.gravity_m_s2
        # φ̇ = ω + ½ φ × ω + (1/12) φ × (φ × ω)
        cx, cy, cz = fy * wz - fz * wy, fz * wx - fx * wz, fx * wy - fy * wx
        ccx, ccy, ccz = fy * cz - fz * cy, fz * cx - fx * cz, fx * cy - fy * cx
        dfx = wx + 0.5 * cx + ccx / 12.0
        dfy = wy + 0.5 * cy + ccy / 12.0
        dfz = wz + 0.5 * cz + ccz / 12.0
        return (an, ae, ad, dfx, dfy, dfz, dwx, dwy, dwz)

    # Long (about 85 lines) on purpose: step_reference unrolled on floats for the hot path (tests compare the two).
    def step(self, dt_s: float, thrust_n: float, sp: tuple[float, float, float],
             f_ext: tuple[float, float, float] = (0.0, 0.0, 0.0), motors_on: bool = True) -> None:
        """One RK4 step of dt_s (the hot path: :meth:`step_reference` unrolled on plain floats, the same
        arithmetic; tests compare the two). Thrust is clipped to [0, F_max]; motors off: F = 0 and M = 0."""
        p = self.p
        f = self.clip_thrust(thrust_n) if motors_on else 0.0
        if motors_on:
            kx, ky, kz = p.rate_gain_nm_s
        else:
            kx = ky = kz = 0.0
        mx, my, mz = p.moment_max_nm
        jx, jy, jz = p.inertia_kg_m2
        ijx, ijy, ijz = 1.0 / jx, 1.0 / jy, 1.0 / jz
        inv_m, g = 1.0 / p.mass_kg, p.gravity_m_s2
        fen, fee, fed = f_ext[0] * inv_m, f_ext[1] * inv_m, f_ext[2] * inv_m
        fm = f * inv_m
        spx, spy, spz = sp
        qw, qx, qy, qz = self.q
        sqrt, cos, sin = math.sqrt, math.cos, math.sin

        def der(fx: float, fy: float, fz: float, wx: float, wy: float, wz: float) -> tuple:
            # attitude q0 ⊗ exp(φ)
            a2 = fx * fx + fy * fy + fz * fz
            if a2 < 1e-2:  # quat_exp's series
                c = 1.0 + a2 * (-1.0 / 8.0 + a2 * (1.0 / 384.0 + a2 * (-1.0 / 46080.0 + a2 / 10321920.0)))
                sn = 0.5 + a2 * (-1.0 / 48.0 + a2 * (1.0 / 3840.0 + a2 * (-1.0 / 645120.0 + a2 / 185794560.0)))
            else:
                a = sqrt(a2)
                c = cos(0.5 * a)
                sn = sin(0.5 * a) / a
            bx, by, bz = sn * fx, sn * fy, sn * fz
            w = qw * c - qx * bx - qy * by - qz * bz
            x = qw * bx + qx * c + qy * bz - qz * by
            y = qw * by - qx * bz + qy * c + qz * bx
            z = qw * bz + qx * by - qy * bx + qz * c
            m1 = kx * (spx - wx)
            m1 = mx if m1 > mx else (-mx if m1 < -mx else m1)
            m2 = ky * (spy - wy)
            m2 = my if m2 > my else (-my if m2 < -my else m2)
            m3 = kz * (spz - wz)
            m3 = mz if m3 > mz else (-mz if m3 < -mz else m3)
            hx, hy, hz = jx * wx, jy * wy, jz * wz
            cx, cy, cz = fy * wz - fz * wy, fz * wx - fx * wz, fx * wy - fy * wx
            return ((-fm * 2.0 * (x * z + w * y) + fen),
                    (-fm * 2.0 * (y * z - w * x) + fee),
                    (-fm * (1.0 - 2.0 * (x * x + y * y)) + fed) + g,
                    wx + 0.5 * cx + (fy * cz - fz * cy) / 12.0,
                    wy + 0.5 * cy + (fz * cx - fx * cz) / 12.0,
                    wz + 0.5 * cz + (fx * cy - fy * cx) / 12.0,
                    (m1 - (wy * hz - wz * hy)) * ijx,
                    (m2 - (wz * hx - wx * hz)) * ijy,
                    (m3 - (wx * hy - wy * hx)) * ijz)

        vn0, ve0, vd0, wx0, wy0, wz0 = self.vn, self.ve, self.vd, self.wx, self.wy, self.wz
        h2 = 0.5 * dt_s
        a1 = der(0.0, 0.0, 0.0, wx0, wy0, wz0)
        vn2, ve2, vd2 = vn0 + h2 * a1[0], ve0 + h2 * a1[1], vd0 + h2 * a1[2]
        f2x, f2y, f2z = h2 * a1[3], h2 * a1[4], h2 * a1[5]
        w2x, w2y, w2z = wx0 + h2 * a1[6], wy0 + h2 * a1[7], wz0 + h2 * a1[8]
        a2 = der(f2x, f2y, f2z, w2x, w2y, w2z)
        vn3, ve3, vd3 = vn0 + h2 * a2[0], ve0 + h2 * a2[1], vd0 + h2 * a2[2]
        f3x, f3y, f3z = h2 * a2[3], h2 * a2[4], h2 * a2[5]
        w3x, w3y, w3z = wx0 + h2 * a2[6], wy0 + h2 * a2[7], wz0 + h2 * a2[8]
        a3 = der(f3x, f3y, f3z, w3x, w3y, w3z)
        vn4, ve4, vd4 = vn0 + dt_s * a3[0], ve0 + dt_s * a3[1], vd0 + dt_s * a3[2]
        f4x, f4y, f4z = dt_s * a3[3], dt_s * a3[4], dt_s * a3[5]
        w4x, w4y, w4z = wx0 + dt_s * a3[6], wy0 + dt_s * a3[7], wz0 + dt_s * a3[8]
        a4 = der(f4x, f4y, f4z, w4x, w4y, w4z)
        s6 = dt_s / 6.0
        self.n += s6 * (vn0 + 2.0 * vn2 + 2.0 * vn3 + vn4)
        self.e += s6 * (ve0 + 2.0 * ve2 + 2.0 * ve3 + ve4)
        self.d += s6 * (vd0 + 2.0 * vd2 + 2.0 * vd3 + vd4)
        self.vn = vn0 + s6 * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0])
        self.ve = ve0 + s6 * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1])
        self.vd = vd0 + s6 * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2])
        q1 = quat_mul(self.q, quat_exp(0.0 + s6 * (a1[3] + 2.0 * a2[3] + 2.0 * a3[3] + a4[3]),
                                       0.0 + s6 * (a1[4] + 2.0 * a2[4] + 2.0 * a3[4] + a4[4]),
                                       0.0 + s6 * (a1[5] + 2.0 * a2[5] + 2.0 * a3[5] + a4[5])))
        nq = 1.0 / sqrt(q1[0] * q1[0] + q1[1] * q1[1] + q1[2] * q1[2] + q1[3] * q1[3])
        self.q = (q1[0] * nq, q1[1] * nq, q1[2] * nq, q1[3] * nq)
        self.wx = wx0 + s6 * (a1[6] + 2.0 * a2[6] + 2.0 * a3[6] + a4[6])
        self.wy = wy0 + s6 * (a1[7] + 2.0 * a2[7] + 2.0 * a3[7] + a4[7])
        self.wz = wz0 + s6 * (a1[8] + 2.0 * a2[8] + 2.0 * a3[8] + a4[8])
        self._ground()

    def step_reference(self, dt_s: float, thrust_n: float, sp: tuple[float, float, float],
                       f_ext: tuple[float, float, float] = (0.0, 0.0, 0.0), motors_on: bool = True) -> None:
        """One RK4 step of dt_s written on :meth:`derivative` (the reference for :meth:`step`)."""
        f = self.clip_thrust(thrust_n) if motors_on else 0.0
        q0 = self.q
        der = self.derivative
        y0 = (self.vn, self.ve, self.vd, 0.0, 0.0, 0.0, self.wx, self.wy, self.wz)
        h2 = 0.5 * dt_s
        k1 = der(q0, y0, f, sp, f_ext, motors_on)
        y2 = tuple(a + h2 * b for a, b in zip(y0, k1))
        k2 = der(q0, y2, f, sp, f_ext, motors_on)
        y3 = tuple(a + h2 * b for a, b in zip(y0, k2))
        k3 = der(q0, y3, f, sp, f_ext, motors_on)
        y4 = tuple(a + dt_s * b for a, b in zip(y0, k3))
        k4 = der(q0, y4, f, sp, f_ext, motors_on)
        s6 = dt_s / 6.0
        # positions: their rates are the stage velocities
        self.n += s6 * (y0[0] + 2.0 * y2[0] + 2.0 * y3[0] + y4[0])
        self.e += s6 * (y0[1] + 2.0 * y2[1] + 2.0 * y3[1] + y4[1])
        self.d += s6 * (y0[2] + 2.0 * y2[2] + 2.0 * y3[2] + y4[2])
        y1 = [a + s6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(y0, k1, k2, k3, k4)]
        self.vn, self.ve, self.vd = y1[0], y1[1], y1[2]
        q1 = quat_mul(q0, quat_exp(y1[3], y1[4], y1[5]))
        nq = 1.0 / math.sqrt(q1[0] * q1[0] + q1[1] * q1[1] + q1[2] * q1[2] + q1[3] * q1[3])
        self.q = (q1[0] * nq, q1[1] * nq, q1[2] * nq, q1[3] * nq)
        self.wx, self.wy, self.wz = y1[6], y1[7], y1[8]
        self._ground()

    def _ground(self) -> None:
        gy = self.ground_y_m
        if gy is not None:
            y = -self.d
            if y <= gy:
                vy = -self.vd
                if not self.on_ground:
                    impact = -vy if vy < 0.0 else 0.0
                    if impact > self.max_impact_speed_m_s:
                        self.max_impact_speed_m_s = impact
                    if impact > self.ground_impact_speed_m_s:
                        self.ground_impacts += 1
                self.on_ground = True
                self.d = -gy
                if self.vd > 0.0:
                    self.vd = 0.0
                self.vn = self.ve = 0.0  # no sliding on the ground
            elif self.on_ground:
                self.on_ground = False

    def plane_state(self, frame: PlaneFrame) -> tuple[tuple[float, ...], float, tuple[float, float, float]]:
        """((x, y, θ, vx, vy, θ̇) in the plane, lateral offset, (roll, pitch, yaw)).

        θ is the thrust axis's tilt in the plane, atan2(along u, up) of −R e_z: −pitch (ZYX Euler) exactly
        when yaw is the plane's heading (and |roll| < 90°), but unlike Euler pitch continuous through
        ±90° (scenario (a) starts there). θ̇ = −(R ω)·e, the inertial angular rate about the plane's normal
        (−q, the body pitch rate, when yaw is the heading and roll 0); docs/interfaces.md uses the same two."""
        x, y, lat = frame.from_ned(self.n, self.e, self.d)
        vx = self.vn * frame.un + self.ve * frame.ue
        roll, pitch, yaw = self.euler()
        w, qx, qy, qz = self.q
        tn, te, up = -2.0 * (qx * qz + w * qy), -2.0 * (qy * qz - w * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        theta = math.atan2(tn * frame.un + te * frame.ue, up)
        wn, we, _ = rotate(self.q, (self.wx, self.wy, self.wz))
        return (x, y, theta, vx, -self.vd, -(wn * frame.en + we * frame.ee)), lat, (roll, pitch, yaw)
