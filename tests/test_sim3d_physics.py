"""The bundled vehicle's 3D rigid body: the planar case, each axis's sign, Euler's equation, invariants."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sim_vehicle.config import PlaneConfig, VehicleConfig
from sim_vehicle.physics import Plant, PlantParams
from sim_vehicle.physics3d import (
    Plant3D,
    Plant3DParams,
    PlaneFrame,
    command_for_thrust,
    euler_from_quat,
    quat_exp,
    quat_from_euler,
    quat_mul,
    rotate,
    thrust_from_command,
)

DT = 1e-3
CFG = VehicleConfig()
P2 = PlantParams.from_config(CFG)
P3 = Plant3DParams.from_config(CFG)
HOVER_N = 9.81


def plant3d(pos=(0.0, 0.0, -2.0), vel=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), params=P3,
            ground=None):
    return Plant3D(params, pos, vel, q, rates, ground)


def test_params_map_the_config():
    assert P3.inertia_kg_m2 == (0.25, 0.25, 0.45)
    assert P3.rate_gain_nm_s == pytest.approx((0.25 / 0.02, 0.25 / 0.02, 0.45 / 0.05))
    assert P3.moment_max_nm == (20.0, 20.0, 5.0)
    cfg = replace(CFG, mismatch=replace(CFG.mismatch, inertia_scale=2.0, thrust_scale=1.1, mass_scale=1.2))
    p = Plant3DParams.from_config(cfg)
    assert p.inertia_kg_m2 == pytest.approx((0.5, 0.5, 0.9))
    assert p.rate_gain_nm_s == pytest.approx(P3.rate_gain_nm_s)  # the autopilot is tuned for the nominal J
    assert p.thrust_max_n == pytest.approx(44.0) and p.mass_kg == pytest.approx(1.2)


def test_thrust_curve_golden_values():
    # F = F_max ((1 − k) u + k u²), k = 0.3, F_max = 40
    assert thrust_from_command(0.0, 40.0, 0.3) == 0.0
    assert thrust_from_command(1.0, 40.0, 0.3) == pytest.approx(40.0)
    assert thrust_from_command(0.5, 40.0, 0.3) == pytest.approx(40.0 * (0.35 + 0.075))  # 17.0 N
    assert thrust_from_command(0.5, 40.0, 0.0) == pytest.approx(20.0)  # k = 0: linear
    assert thrust_from_command(0.5, 40.0, 1.0) == pytest.approx(10.0)  # k = 1: quadratic
    assert thrust_from_command(1.7, 40.0, 0.3) == pytest.approx(40.0)  # clipped
    assert thrust_from_command(-0.2, 40.0, 0.3) == 0.0
    # convex for k > 0: below the straight line between the ends
    assert thrust_from_command(0.3, 40.0, 0.3) < 0.3 * 40.0
    for u in (0.0, 0.1, 0.309, 0.5, 0.9, 1.0):
        assert command_for_thrust(thrust_from_command(u, 40.0, 0.3), 40.0, 0.3) == pytest.approx(u, abs=1e-12)
    # hover: 9.81 N of 40 at k = 0.3 needs u = 0.30898...
    u_h = command_for_thrust(9.81, 40.0, 0.3)
    assert 0.3 * u_h * u_h + 0.7 * u_h == pytest.approx(9.81 / 40.0)


def test_quaternion_helpers_golden():
    # roll 0.1 rad (right wing down): body +y (right wing) points partly down
    q = quat_from_euler(0.1, 0.0, 0.0)
    assert euler_from_quat(q) == pytest.approx((0.1, 0.0, 0.0))
    r = rotate(q, (0.0, 1.0, 0.0))
    assert r[2] == pytest.approx(math.sin(0.1)) and r[1] == pytest.approx(math.cos(0.1))
    # yaw 90°: body +x (nose) points east
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    assert rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)
    # pitch up 0.2: the nose points up (−down)
    q = quat_from_euler(0.0, 0.2, 0.0)
    assert rotate(q, (1.0, 0.0, 0.0))[2] == pytest.approx(-math.sin(0.2))
    # ZYX round trip and exp/compose
    q = quat_from_euler(0.3, -0.4, 2.5)
    assert euler_from_quat(q) == pytest.approx((0.3, -0.4, 2.5))
    qa = quat_mul(quat_exp(0.0, 0.0, 0.7), quat_exp(0.0, 0.0, 0.5))
    assert qa == pytest.approx(quat_exp(0.0, 0.0, 1.2))


def _planar_and_3d(setpoints, initial2, n_steps_each, fx=0.0, fy=0.0, ground=None):
    x, y, th, vx, vy, w = initial2
    p2 = Plant(P2, initial2, ground)
    p3 = Plant3D(P3, (x, 0.0, -y), (vx, 0.0, -vy), quat_from_euler(0.0, -th, 0.0), (0.0, -w, 0.0), ground)
    frame = PlaneFrame(PlaneConfig())
    worst = 0.0
    for thrust, q_sp in setpoints:
        for _ in range(n_steps_each):
            p2.step(DT, thrust, q_sp, fx, fy)
            p3.step(DT, thrust, (0.0, q_sp, 0.0), (fx, 0.0, -fy))
            s3, lat, (roll, _, yaw) = p3.plane_state(frame)
            worst = max(worst, max(abs(a - b) for a, b in zip(p2.state, s3)))
            assert lat == 0.0 and roll == 0.0 and yaw == 0.0
    return worst, p2, p3


def test_pure_pitch_flight_reproduces_the_planar_vehicle():
    # the sign test of the whole 3D model: same setpoints, heading 0, k = 0 thrust given in newtons
    rng = np.random.default_rng(3)
    sps = [(float(rng.uniform(0.0, 30.0)), float(rng.uniform(-3.0, 3.0))) for _ in range(400)]
    worst, p2, p3 = _planar_and_3d(sps, (0.5, 2.0, 0.1, 0.3, -0.2, 0.4), 4, fx=0.7, fy=-0.3)
    assert worst < 1e-9, worst
    # the flight was not trivial: it moved and rotated
    assert abs(p2.x - 0.5) > 0.5 and abs(p2.theta - 0.1) > 0.1


def test_pure_pitch_equivalence_with_saturation_and_ground():
    sps = [(0.0, 50.0)] * 5 + [(5.0, -40.0)] * 5 + [(0.0, 0.0)] * 200
    worst, p2, p3 = _planar_and_3d(sps, (0.0, 0.5, 0.0, 1.0, 0.0, 0.0), 4, ground=0.0)
    assert worst < 1e-9, worst
    assert p2.on_ground and p3.on_ground and p2.ground_impacts == p3.ground_impacts == 1


def test_positive_roll_rate_rolls_right_and_accelerates_east():
    p = plant3d()
    for _ in range(100):  # 0.1 s of roll rate 0.5 rad/s at hover thrust
        p.step(DT, HOVER_N, (0.5, 0.0, 0.0))
    roll, pitch, yaw = p.euler()
    assert roll > 0.03 and abs(pitch) < 1e-12 and abs(yaw) < 1e-12
    assert p.wx > 0.4
    assert p.ve > 0.0 and abs(p.vn) < 1e-12  # right wing down: thrust tilts toward +east
    # finite difference of the derivative: roll rate grows at (J/τ)(p_sp − p)/J
    y = (0.0,) * 6 + (0.0, 0.0, 0.0)
    d = p.derivative((1.0, 0.0, 0.0, 0.0), y, HOVER_N, (0.5, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert d[6] == pytest.approx(0.5 / 0.02) and d[7] == 0.0 and d[8] == 0.0


def test_positive_yaw_rate_turns_north_toward_east():
    p = plant3d()
    for _ in range(500):
        p.step(DT, HOVER_N, (0.0, 0.0, 0.5))
    roll, pitch, yaw = p.euler()
    assert yaw > 0.15 and abs(roll) < 1e-12 and abs(pitch) < 1e-12
    nose = rotate(p.q, (1.0, 0.0, 0.0))
    assert nose[1] > 0.15 and nose[0] > 0.0  # the nose swung from north toward east
    # yaw loop: first order with τ_yaw = 0.05 s, unsaturated (M = 9 · 0.5 < 5): r(t) = 0.5 (1 − e^(−t/τ))
    assert p.wz == pytest.approx(0.5 * (1.0 - math.exp(-0.5 / 0.05)), abs=1e-7)


def test_nose_down_pitch_accelerates_north_at_heading_zero_and_along_u_at_heading():
    # pitch −0.1 (nose down) accelerates north; yawed to 90° the same pitch accelerates east
    for yaw, axis in ((0.0, 0), (math.pi / 2, 1)):
        p = plant3d(q=quat_from_euler(0.0, -0.1, yaw))
        p.step(DT, 20.0, (0.0, 0.0, 0.0))
        v = (p.vn, p.ve)
        assert v[axis] == pytest.approx(20.0 * math.sin(0.1) * DT, rel=1e-6)
        assert abs(v[1 - axis]) < 1e-12


def test_torque_free_spin_conserves_angular_momentum_in_ned_and_the_quaternion_norm():
    # motors off, free fall: no moment; an asymmetric body tumbles (gyroscopic term), L_ned = R J ω constant
    p = plant3d(q=quat_from_euler(0.2, 0.1, -0.3), rates=(2.0, 0.5, -3.0))
    j = P3.inertia_kg_m2

    def l_ned():
        return np.array(rotate(p.q, (j[0] * p.wx, j[1] * p.wy, j[2] * p.wz)))

    def energy():
        return 0.5 * (j[0] * p.wx ** 2 + j[1] * p.wy ** 2 + j[2] * p.wz ** 2)

    l0, e0 = l_ned(), energy()
    w0 = (p.wx, p.wy, p.wz)
    for _ in range(5000):
        p.step(DT, 0.0, (0.0, 0.0, 0.0), motors_on=False)
        assert abs(sum(c * c for c in p.q) - 1.0) < 1e-14
    assert np.linalg.norm(l_ned() - l0) < 1e-7 * np.linalg.norm(l0)
    assert energy() == pytest.approx(e0, rel=1e-8)
    # the body rates did change (the gyroscopic term acted): not a trivial spin
    assert max(abs(a - b) for a, b in zip((p.wx, p.wy, p.wz), w0)) > 0.5
    # the free fall is exact
    assert p.d == pytest.approx(-2.0 + 0.5 * 9.81 * 25.0, abs=1e-8)


def test_gyroscopic_term_sign_by_finite_difference():
    # J ω̇ = −ω × J ω with ω = (1, 0, 1): (ω × Jω)_y = ω_z J_x ω_x − ω_x J_z ω_z = (J_x − J_z)
    p = plant3d()
    y = (0.0,) * 6 + (1.0, 0.0, 1.0)
    d = p.derivative((1.0, 0.0, 0.0, 0.0), y, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)
    jx, jy, jz = P3.inertia_kg_m2
    assert d[7] == pytest.approx(-(jx - jz) / jy)  # +0.8 rad/s²
    assert d[6] == 0.0 and d[8] == 0.0


def test_rk4_step_matches_a_fine_reference_quaternion_integration():
    # a tumbling, thrusting body against RK4 on the raw quaternion with a step 100 times smaller
    def ref_deriv(s, f, sp):
        vn, ve, vd, qw, qx, qy, qz, wx, wy, wz = s[3:]
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        q = (qw / n, qx / n, qy / n, qz / n)
        m = []
        for k, mm, a, b in zip(P3.rate_gain_nm_s, P3.moment_max_nm, sp, (wx, wy, wz)):
            m.append(max(-mm, min(mm, k * (a - b))))
        jx, jy, jz = P3.inertia_kg_m2
        h = (jx * wx, jy * wy, jz * wz)
        dw = ((m[0] - (wy * h[2] - wz * h[1])) / jx, (m[1] - (wz * h[0] - wx * h[2])) / jy,
              (m[2] - (wx * h[1] - wy * h[0])) / jz)
        t = rotate(q, (0.0, 0.0, -f))
        dq = quat_mul((qw, qx, qy, qz), (0.0, wx, wy, wz))
        return (vn, ve, vd, t[0], t[1], t[2] + 9.81) + tuple(0.5 * c for c in dq) + dw

    q0 = quat_from_euler(0.3, -0.2, 1.0)
    s = (0.0, 0.0, -3.0, 0.1, 0.0, 0.0) + q0 + (0.5, -1.0, 2.0)
    p = plant3d(pos=s[:3], vel=s[3:6], q=q0, rates=s[10:])
    sp = (1.5, -0.5, 0.8)
    h = DT / 100
    for _ in range(200):
        p.step(DT, 12.0, sp)
        for _ in range(100):
            k1 = ref_deriv(s, 12.0, sp)
            k2 = ref_deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k1)), 12.0, sp)
            k3 = ref_deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k2)), 12.0, sp)
            k4 = ref_deriv(tuple(a + h * b for a, b in zip(s, k3)), 12.0, sp)
            s = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
    qn = math.sqrt(sum(c * c for c in s[6:10]))
    qref = tuple(c / qn for c in s[6:10])
    assert (p.n, p.e, p.d) == pytest.approx(s[:3], abs=1e-9)
    assert (p.vn, p.ve, p.vd) == pytest.approx(s[3:6], abs=1e-9)
    assert euler_from_quat(p.q) == pytest.approx(euler_from_quat(qref), abs=1e-10)
    # the rate loops (τ = 20 ms) carry RK4's own truncation error at 1 ms: ~1e-10 between the two step sizes
    assert (p.wx, p.wy, p.wz) == pytest.approx(s[10:], abs=1e-9)


def test_plane_frame_mapping_golden():
    f = PlaneFrame(PlaneConfig(heading_rad=math.pi / 2, offset_m=1.0))
    # heading 90°: +x is east, the lateral axis e points south (right of east)
    assert f.to_ned(2.0, 3.0, 0.5) == pytest.approx((-1.5, 2.0, -3.0))
    assert f.from_ned(-1.5, 2.0, -3.0) == pytest.approx((2.0, 3.0, 0.5))
    f0 = PlaneFrame(PlaneConfig(heading_rad=0.0, offset_m=0.0))
    assert f0.to_ned(2.0, 3.0, 0.5) == (2.0, 0.5, -3.0)  # 0.5 m right of the plane at heading 0: east 0.5
    assert PlaneFrame(PlaneConfig(offset_m=2.0), use_offset=False).to_ned(1.0, 1.0) == (1.0, 0.0, -1.0)


def test_ground_floor_in_3d():
    p = plant3d(pos=(0.0, 0.0, -0.001), vel=(1.0, 0.5, 2.0), ground=0.0)
    p.step(DT, 0.0, (0.0, 0.0, 0.0))
    assert p.d == 0.0 and p.vn == 0.0 and p.ve == 0.0 and p.vd == 0.0 and p.on_ground
    assert p.ground_impacts == 1 and p.max_impact_speed_m_s == pytest.approx(2.0, abs=0.01)


def test_the_unrolled_step_is_the_reference_step():
    rng = np.random.default_rng(11)
    a = plant3d(q=quat_from_euler(0.3, -0.2, 1.0), rates=(0.5, -1.0, 2.0), vel=(0.1, 0.2, -0.3))
    b = plant3d(q=quat_from_euler(0.3, -0.2, 1.0), rates=(0.5, -1.0, 2.0), vel=(0.1, 0.2, -0.3))
    for i in range(2000):
        f = float(rng.uniform(0.0, 45.0))
        sp = tuple(float(v) for v in rng.uniform(-40.0, 40.0, 3))  # saturating the loops too
        fe = tuple(float(v) for v in rng.uniform(-2.0, 2.0, 3))
        on = i % 97 != 0
        a.step(DT, f, sp, fe, on)
        b.step_reference(DT, f, sp, fe, on)
        sa = (a.n, a.e, a.d, a.vn, a.ve, a.vd, *a.q, a.wx, a.wy, a.wz)
        sb = (b.n, b.e, b.d, b.vn, b.ve, b.vd, *b.q, b.wx, b.wy, b.wz)
        assert max(abs(x - y) for x, y in zip(sa, sb)) < 1e-9


def test_quat_exp_series_and_closed_form_agree_at_the_switch():
    for a in (1e-6, 1e-3, 0.05, 0.0999, 0.1001, 0.5, 3.0):
        v = np.array([0.3, -0.5, 0.8])
        v = v / np.linalg.norm(v) * a
        q = quat_exp(*v)
        exact = (math.cos(a / 2), *(math.sin(a / 2) * v / a))
        assert q == pytest.approx(exact, abs=2e-16)


def test_euler_at_gimbal_lock_reports_roll_zero_and_the_defined_combination():
    for pitch, sign in ((math.pi / 2, -1.0), (-math.pi / 2, 1.0)):
        q = quat_from_euler(0.2, pitch, 0.5)
        roll, p, yaw = euler_from_quat(q)
        assert roll == 0.0 and p == pytest.approx(pitch)
        assert yaw == pytest.approx(0.5 + sign * 0.2)
        # the same attitude
        assert quat_from_euler(roll, p, yaw) == pytest.approx(q, abs=1e-12)


def test_plane_state_theta_rate_is_the_rate_about_the_plane_normal():
    # heading 0.4, yaw at the heading, a pitch rate q: θ̇ = −q; with a yaw error the body pitch axis leaves e
    f = PlaneFrame(PlaneConfig(heading_rad=0.4))
    p = plant3d(q=quat_from_euler(0.0, -0.3, 0.4), rates=(0.0, 0.7, 0.0))
    st, lat, _ = p.plane_state(f)
    assert st[2] == pytest.approx(0.3, abs=1e-12) and st[5] == pytest.approx(-0.7, abs=1e-12)
    p = plant3d(q=quat_from_euler(0.0, 0.0, 0.4 + 0.5), rates=(0.0, 0.7, 0.0))
    assert p.plane_state(f)[0][5] == pytest.approx(-0.7 * math.cos(0.5), abs=1e-12)
    # finite difference: θ(t + h) − θ(t) over h matches θ̇ for a tumbling attitude near the plane
    p = plant3d(q=quat_from_euler(0.05, -0.3, 0.45), rates=(0.2, 0.7, -0.3))
    th0, w0 = p.plane_state(f)[0][2], p.plane_state(f)[0][5]
    for _ in range(10):
        p.step(1e-4, 0.0, (0.2, 0.7, -0.3), motors_on=False)
    assert (p.plane_state(f)[0][2] - th0) / 1e-3 == pytest.approx(w0, rel=0.05)
