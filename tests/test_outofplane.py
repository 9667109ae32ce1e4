"""3D vehicles on the companion side: the plane inside NED, the out-of-plane hold, the thrust map and its
online scale estimate, the autopilot profiles' HEARTBEAT decoding and selection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.outofplane import OutOfPlaneGains, out_of_plane_rates, tilt_compensation
from companion.estimation.hover import (
    HoverEstimatorConfig,
    HoverThrustEstimator,
    thrust_curve,
    thrust_curve_inverse,
)
from companion.exit_codes import ExitCode
from companion.mavlink.frames import Plane, plane_attitude_from_euler, plane_position_from_ned
from companion.model.angles import wrap_angle_rad
from companion.mavlink.session import OffboardSession, SessionError
from companion.mavlink.telemetry import VehicleHeartbeat
from companion.runtime.setpoint import ThrustMapper, ThrustScale


def _R(roll, pitch, yaw):
    cf, sf, ct, st, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    Rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    return Rz @ Ry @ Rx


def _euler(R):
    return (math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0]))), math.atan2(R[1, 0], R[0, 0]))


# ------------------------------------------------------------------------------------------------ frames
def test_planar_golden_values_hold_at_zero_roll_and_yaw():
    a = plane_attitude_from_euler(Plane(), 0.0, -0.1745, 0.0, 0.0, 0.3, 0.0)  # nose down 10°
    assert a.theta_rad == pytest.approx(0.1745, abs=1e-15)
    assert a.theta_rate_rad_s == pytest.approx(-0.3, abs=1e-15)
    assert a.thrust_lateral == 0.0 and a.thrust_up == pytest.approx(math.cos(0.1745))
    p = plane_position_from_ned(Plane(), 2.0, 0.0, -3.0, 1.0, 0.0, -1.0)
    assert (p.x_m, p.y_m, p.vx_m_s, p.vy_m_s, p.lateral_m) == (2.0, 3.0, 1.0, 1.0, 0.0)


def test_position_in_a_rotated_offset_plane():
    east = Plane(heading_rad=math.pi / 2, offset_m=1.0)  # the plane's +x points east, offset 1 m south of it
    p = plane_position_from_ned(east, -1.5, 2.0, -3.0, 0.2, 1.0, 0.5)
    assert p.x_m == pytest.approx(2.0) and p.y_m == 3.0
    # e = (-sin h, cos h) = (-1, 0): south is +e; north = -1.5 means 1.5 m south, the plane is at 1.0
    assert p.lateral_m == pytest.approx(0.5)
    assert p.vx_m_s == pytest.approx(1.0) and p.vy_m_s == -0.5 and p.lateral_rate_m_s == pytest.approx(-0.2)
    # right of the plane at heading 0 is east
    assert plane_position_from_ned(Plane(), 0.0, 0.5, 0.0, 0, 0, 0).lateral_m == 0.5


def test_thrust_axis_components_match_the_rotation_matrix():
    rng = np.random.default_rng(3)
    for _ in range(200):
        roll, pitch, yaw, h = rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-3, 3), rng.uniform(-3, 3)
        a = plane_attitude_from_euler(Plane(h), roll, pitch, yaw, 0, 0, 0)
        t = -_R(roll, pitch, yaw)[:, 2]  # NED
        u, e = np.array([math.cos(h), math.sin(h), 0]), np.array([-math.sin(h), math.cos(h), 0])
        assert a.thrust_up == pytest.approx(-t[2], abs=1e-12)
        assert a.thrust_along == pytest.approx(t @ u, abs=1e-12)
        assert a.thrust_lateral == pytest.approx(t @ e, abs=1e-12)
        assert a.theta_rad == pytest.approx(math.atan2(t @ u, -t[2]), abs=1e-12)
        assert a.yaw_error_rad == pytest.approx(wrap_angle_rad(yaw - h), abs=1e-12)


def test_theta_rate_is_the_finite_difference_of_theta_when_the_thrust_lies_in_the_plane():
    """With the thrust axis in the plane (t_e = 0: tan φ = sin ϑ tan Δ) dθ/dt = −ω_NED·e exactly; checked by
    rotating the body with its rates over a short step (a sign error in any term fails this)."""
    rng = np.random.default_rng(5)
    dt = 1e-6
    for _ in range(100):
        pitch, d, h = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
        roll = math.atan(math.sin(pitch) * math.tan(d))
        w = rng.uniform(-2, 2, 3)
        plane = Plane(h)
        a0 = plane_attitude_from_euler(plane, roll, pitch, h + d, *w)
        assert abs(a0.thrust_lateral) < 1e-12
        R = _R(roll, pitch, h + d)
        th = np.linalg.norm(w) * dt
        k = w / np.linalg.norm(w)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R1 = R @ (np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K)  # body rates: right-multiplied
        a1 = plane_attitude_from_euler(plane, *_euler(R1), 0, 0, 0)
        assert (a1.theta_rad - a0.theta_rad) / dt == pytest.approx(a0.theta_rate_rad_s, abs=1e-4)


def test_theta_ignores_roll_when_the_yaw_is_on_the_heading():
    for roll in (-0.3, 0.0, 0.2):
        assert plane_attitude_from_euler(Plane(0.4), roll, -0.2, 0.4, 0, 0, 0).theta_rad == pytest.approx(0.2)


# ------------------------------------------------------------------------------------------------ the hold
G = OutOfPlaneGains(2.25, 3.0, 0.3, 8.0, 3.0, 3.0, 1.2, 9.81)  # gains of their own, not the defaults


def test_out_of_plane_signs():
    c = out_of_plane_rates(G, 0.5, 0.0, 0.0, 0.0)  # right of the plane: roll left (negative), roll rate negative
    assert c.roll_wanted_rad == pytest.approx(-2.25 * 0.5 / 9.81) and c.roll_rate_rad_s < 0 and c.yaw_rate_rad_s == 0
    c = out_of_plane_rates(G, 0.0, -0.4, 0.0, 0.0)  # moving left: roll right
    assert c.roll_wanted_rad == pytest.approx(3.0 * 0.4 / 9.81)
    c = out_of_plane_rates(G, 0.0, 0.0, 0.1, 0.0)  # rolled right: roll back
    assert c.roll_rate_rad_s == pytest.approx(-0.8)
    c = out_of_plane_rates(G, 0.0, 0.0, 0.0, 0.2)  # yawed right of the heading: yaw left
    assert c.yaw_rate_rad_s == pytest.approx(-0.6)
    c = out_of_plane_rates(G, 100.0, 0.0, 0.0, 3.0)  # clipped
    assert c.roll_wanted_rad == -0.3 and c.roll_rate_rad_s == -2.4 and c.yaw_rate_rad_s == -3.0
    assert out_of_plane_rates(G, 0.0, 0.0, 0.0, 0.0) == out_of_plane_rates(G, -0.0, 0.0, 0.0, 0.0)


def test_out_of_plane_loop_brings_a_point_mass_back_to_the_plane():
    """A small-angle closed loop (lateral accel g·sin φ, roll following its rate) converges with no overshoot
    beyond 20 % of the initial offset."""
    lat, v, roll, dt = 0.5, 0.0, 0.0, 0.004
    peak = 0.0
    for i in range(int(8 / dt)):
        c = out_of_plane_rates(G, lat, v, roll, 0.0)
        roll += c.roll_rate_rad_s * dt
        v += 9.81 * math.sin(roll) * dt
        lat += v * dt
        if i * dt > 1.0:
            peak = max(peak, -lat)
    assert abs(lat) < 0.01 and peak < 0.1


def test_tilt_compensation():
    assert tilt_compensation(0.0, 1.2) == 1.0
    assert tilt_compensation(0.5, 1.2) == pytest.approx(1 / math.sqrt(0.75))
    assert tilt_compensation(-0.5, 1.2) == pytest.approx(1 / math.sqrt(0.75))
    assert tilt_compensation(0.9, 1.2) == 1.2


# ------------------------------------------------------------------------------------------------ thrust map
def test_thrust_curve_golden_values_and_inverse():
    assert thrust_curve(0.5, 0.3) == pytest.approx(0.7 * 0.5 + 0.3 * 0.25)
    assert thrust_curve(1.0, 0.3) == 1.0 and thrust_curve(0.0, 0.3) == 0.0
    for k in (0.0, 0.3, 1.0):
        for u in np.linspace(0, 1, 21):
            assert thrust_curve_inverse(thrust_curve(u, k), k) == pytest.approx(u, abs=1e-12)


def test_thrust_mapper_round_trip_and_linear_case():
    m = ThrustMapper(40.0, 0.3)
    for F in (0.5, 9.81, 20.0, 39.9):
        u, clipped = m.normalised(F)
        assert not clipped and m.force_n(u) == pytest.approx(F)
    assert m.normalised(-1.0) == (0.0, True) and m.normalised(41.0) == (1.0, True)
    lin, old = ThrustMapper(40.0), ThrustScale(1 / 40.0)
    for F in (0.0, 5.0, 39.0, 45.0):
        assert lin.normalised(F) == pytest.approx(old.normalised(F))
    # a curved map commands less than the linear one below full thrust (c(u) < u)
    assert ThrustMapper(40.0, 0.3).normalised(9.81)[0] > ThrustMapper(40.0).normalised(9.81)[0]
    with pytest.raises(ValueError):
        ThrustMapper(0.0)


# ------------------------------------------------------------------------------------------------ hover estimate
def _fly(est, s_true, k, seconds, seed=1, bump_at=None, dt=0.004):
    rng = np.random.default_rng(seed)
    v = 0.0
    h = thrust_curve_inverse(9.81 / s_true, k)
    for i in range(int(seconds / dt)):
        t = 10.0 + i * dt
        u = h + 0.05 * math.sin(2 * t)
        up = math.cos(0.2 * math.sin(t))
        meas = v + rng.normal(0, 0.02) + (3.0 if bump_at is not None and bump_at <= t < bump_at + 0.2 else 0.0)
        est.add(t, meas, up, u)
        v += (s_true * thrust_curve(u, k) * up - 9.81) * dt
    return h


@pytest.mark.parametrize("wrong", [1.2, 0.8])
def test_hover_estimate_converges_from_20_percent_wrong(wrong):
    k, s_true = 0.3, 40.0
    h_true = thrust_curve_inverse(9.81 / s_true, k)
    s0 = 9.81 / thrust_curve(h_true * wrong, k)
    est = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, k, s0))
    _fly(est, s_true, k, 5.0)
    assert est.hover_thrust == pytest.approx(h_true, rel=0.01)
    assert abs(est.hover_thrust - h_true) < 3 * est.sigma_fraction * h_true + 1e-3
    assert est.updates >= 45 and est.gated == 0


def test_hover_estimate_gates_a_velocity_jump_and_ignores_old_samples():
    k, s_true = 0.0, 40.0
    est = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, k, s_true))
    _fly(est, s_true, k, 2.0, bump_at=11.0)
    assert est.gated >= 2  # into the 0.2 s offset and out of it
    assert est.scale_n == pytest.approx(s_true, rel=0.01)
    n = est.updates
    assert est.add(10.0, 0.0, 1.0, 0.3) is False and est.updates == n  # an old sample changes nothing


def test_hover_estimate_restarts_its_window_after_a_gap():
    est = HoverThrustEstimator(HoverEstimatorConfig(1.0, 9.81, 0.0, 40.0, window_s=0.1))
    est.add(0.0, 0.0, 1.0, 0.25)
    est.add(0.05, 0.0, 1.0, 0.25)
    assert est.add(5.0, -40.0, 1.0, 0.25) is False  # 4.95 s later: no window spans the gap
    assert est.updates == 0


# ------------------------------------------------------------------------------------------------ profiles
def _hb(autopilot, custom_mode, armed=True):
    return VehicleHeartbeat(0x81 | (0x80 if armed else 0), custom_mode, 4, armed, (custom_mode >> 16) & 0xFF,
                            (custom_mode >> 24) & 0xFF, autopilot, 2)


def test_ardupilot_heartbeat_modes():
    assert _hb(3, 4).offboard and _hb(3, 20).offboard and not _hb(3, 5).offboard
    assert _hb(3, 5).hold and _hb(3, 17).hold and not _hb(3, 4).hold
    assert _hb(3, 9).landing and _hb(3, 4).mode_name() == "GUIDED" and _hb(3, 20).mode_name() == "GUIDED_NOGPS"
    # the same numbers mean something else on PX4: 6 << 16 is OFFBOARD there, 4 is nothing
    assert _hb(12, 6 << 16).offboard and not _hb(12, 4).offboard and not _hb(3, 6 << 16).offboard
    assert _hb(12, (4 << 16) | (6 << 24)).landing


class _FakeLink:
    class config:  # noqa: N801
        target_system, target_component = 1, 1


def test_profile_selection_checks_the_configuration():
    s = OffboardSession(_FakeLink(), lambda t: None, lambda: 0.0, 1.0, 1)
    assert s.select_profile("auto", _hb(3, 5)) == "ardupilot" and s.profile == "ardupilot"
    assert s.select_profile("px4", _hb(12, 4 << 16)) == "px4"
    with pytest.raises(SessionError) as e:
        s.select_profile("px4", _hb(3, 5))
    assert e.value.code == ExitCode.CONFIG and "autopilot.profile" in str(e.value) and "ArduPilot" in str(e.value)
    with pytest.raises(SessionError) as e:
        s.select_profile("auto", _hb(8, 0))
    assert e.value.code == ExitCode.REFUSED and "only PX4 (12) and ArduPilot (3)" in str(e.value)


def _axes(roll, pitch, yaw_err):
    from companion.mavlink.frames import plane_attitude_from_euler

    return plane_attitude_from_euler(Plane(), roll, pitch, yaw_err, 0, 0, 0).body_axes


def test_axes_hold_agrees_with_the_euler_form_at_small_angles():
    from companion.control.outofplane import out_of_plane_rates_axes

    for roll, yaw, lat, lat_rate in ((0.02, 0.0, 0.0, 0.0), (0.0, 0.03, 0.0, 0.0), (0.0, 0.0, 0.05, 0.02),
                                     (-0.01, 0.02, -0.03, 0.01)):
        e = out_of_plane_rates(G, lat, lat_rate, roll, yaw)
        a = out_of_plane_rates_axes(G, lat, lat_rate, _axes(roll, 0.0, yaw))
        assert a.roll_rate_rad_s == pytest.approx(e.roll_rate_rad_s, abs=2e-3)
        assert a.yaw_rate_rad_s == pytest.approx(e.yaw_rate_rad_s, abs=2e-3)
    assert out_of_plane_rates_axes(G, 0.0, 0.0, _axes(0.0, -0.7, 0.0)).roll_rate_rad_s == 0.0  # in the plane


def test_axes_hold_turns_the_body_toward_its_target_at_any_pitch_including_90_degrees():
    """The rates it commands, applied for a short step, always reduce the angle between the body y-axis and
    its target (a sign error in either rate or in the target fails this); pitched 90°, a heading error is
    taken out by the roll rate (about the vertical there), not the yaw rate."""
    from companion.control.outofplane import out_of_plane_rates_axes

    big = OutOfPlaneGains(2.25, 3.0, 0.3, 8.0, 3.0, 100.0, 1.2, 9.81)
    rng = np.random.default_rng(11)
    for _ in range(300):
        roll, pitch, yaw = rng.uniform(-0.4, 0.4), rng.uniform(-1.5707963, 1.5707963), rng.uniform(-0.4, 0.4)
        lat, lat_rate = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
        ax = np.array(_axes(roll, pitch, yaw)).reshape(3, 3)  # rows: b_x, b_y, b_z in (u, e, down)
        cmd = out_of_plane_rates_axes(big, lat, lat_rate, tuple(ax.ravel()))
        t = -ax[2]
        tin = np.array([t[0], 0.0, t[2]]) / np.hypot(t[0], t[2])
        c, s = math.cos(cmd.roll_wanted_rad), math.sin(cmd.roll_wanted_rad)
        want = np.array([0.0, c, 0.0]) - s * tin
        w = cmd.roll_rate_rad_s * ax[0] + cmd.yaw_rate_rad_s * ax[2]  # in the plane's basis
        dt = 1e-4
        by1 = ax[1] + dt * np.cross(w, ax[1])
        before = math.acos(min(1.0, float(ax[1] @ want)))
        after = math.acos(min(1.0, float(by1 @ want / np.linalg.norm(by1))))
        if before > 1e-6:
            assert after < before
    level = out_of_plane_rates_axes(G, 0.0, 0.0, _axes(0.0, 0.0, 0.1))
    pitched = out_of_plane_rates_axes(G, 0.0, 0.0, _axes(0.0, -1.5707963267948966, 0.1))
    assert level.yaw_rate_rad_s < 0 and abs(level.roll_rate_rad_s) < 1e-12
    assert abs(pitched.yaw_rate_rad_s) < 1e-6 and abs(pitched.roll_rate_rad_s) > 0.5
