"""The lateral hold's integral action and its rate from positions (companion/control/outofplane.py, LateralHold),
through the actuator that flies it, and the configuration rule that keeps it stable."""

from __future__ import annotations

import dataclasses
import math

import pytest
import yaml

from companion.config.companion import load_companion_config
from companion.config.errors import ConfigError
from companion.control.outofplane import (
    LateralHold,
    OutOfPlaneGains,
    out_of_plane_rates,
    out_of_plane_rates_axes,
    out_of_plane_rates_held,
)

LEVEL = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
PD = OutOfPlaneGains(6.25, 5.0, 0.3, 8.0, 3.0, 3.0, 1.2, 9.81)
PID = dataclasses.replace(PD, lateral_ki_per_s3=5.0, max_integral_roll_rad=0.1)


def test_integral_golden_value_and_sign():
    # right of the plane by 0.2 m for 0.5 s (51 samples 10 ms apart): integral 0.2 * 0.5 = 0.1 m s; roll wanted
    # -(kp 0.2 + ki 0.1) / g, more to the left than the PD's alone
    hold = LateralHold(PID)
    for k in range(51):
        c = out_of_plane_rates_held(PID, hold, 1000 + 10 * k, 0.2, 0.0, LEVEL)
    assert hold.integral_m_s == pytest.approx(0.1, rel=1e-12)
    assert c.roll_wanted_rad == pytest.approx(-(6.25 * 0.2 + 5.0 * 0.1) / 9.81, rel=1e-12)
    assert c.roll_wanted_rad < out_of_plane_rates(PD, 0.2, 0.0, 0.0, 0.0).roll_wanted_rad < 0.0
    assert c.roll_rate_rad_s < 0.0  # level: roll left now


def test_integral_is_bounded_and_unwinds():
    hold = LateralHold(PID)
    for k in range(2000):  # 20 s at 1 m right of the plane
        hold.update(10 * k, 1.0, 0.0)
    assert PID.lateral_ki_per_s3 * hold.integral_m_s / 9.81 == pytest.approx(0.1, rel=1e-12)
    for k in range(2000, 2010):  # back left of the plane: the integral shrinks at once (no wind-up to unwind)
        hold.update(10 * k, -1.0, 0.0)
    assert hold.integral_m_s == pytest.approx(0.1 * 9.81 / 5.0 - 0.1, rel=1e-9)


def test_without_integral_and_reported_rate_it_is_the_pd_law_bit_for_bit():
    hold = LateralHold(PD)
    for k, (lat, v) in enumerate([(0.3, -0.1), (0.25, -0.2), (-0.1, 0.4)]):
        assert out_of_plane_rates_held(PD, hold, 10 * k, lat, v, LEVEL) == out_of_plane_rates_axes(PD, lat, v, LEVEL)


def test_rate_from_positions_ignores_a_biased_reported_rate():
    g = dataclasses.replace(PD, lateral_rate_source="positions", lateral_rate_filter_tau_s=0.1)
    hold = LateralHold(g)
    for k in range(300):  # moving right at 0.5 m/s while the vehicle reports -0.3 m/s
        rate, _ = hold.update(10 * k, 0.5 * 0.01 * k, -0.3)
    assert rate == pytest.approx(0.5, abs=1e-9)
    # a repeated (not newer) sample changes nothing
    assert hold.update(10 * 299, 7.0, 9.0) == (rate, 0.0)


def _closed_loop(g: OutOfPlaneGains, bias_accel: float, rate_bias: float, t_end_s: float = 20.0) -> float:
    """Small-angle lateral loop (lateral accel g·φ + a steady bias, φ following its rate setpoint), positions
    every 10 ms with a reported rate off by ``rate_bias``; the lateral at the end."""
    hold = LateralHold(g)
    lat, v, roll, dt = 0.5, 0.0, 0.0, 0.002
    for i in range(int(t_end_s / dt)):
        if i % 5 == 0:
            c = out_of_plane_rates_held(g, hold, 2 * i, lat, v + rate_bias, (1, 0, 0, 0, math.cos(roll),
                                        math.sin(roll), 0, -math.sin(roll), math.cos(roll)))
        roll += c.roll_rate_rad_s * dt
        v += (9.81 * math.sin(roll) + bias_accel) * dt
        lat += v * dt
    return lat


def test_integral_removes_the_offset_a_steady_lateral_force_leaves():
    bias = 9.81 * 0.03  # an attitude estimate 0.03 rad off in roll
    pd_off = _closed_loop(PD, bias, 0.0)
    assert pd_off == pytest.approx(bias / 6.25, rel=0.05)  # the PD's steady offset, g δφ / kp
    assert abs(_closed_loop(PID, bias, 0.0)) < 0.005


def test_positions_rate_removes_the_offset_a_biased_velocity_leaves():
    g = dataclasses.replace(PD, lateral_rate_source="positions")
    assert _closed_loop(PD, 0.0, -0.35) == pytest.approx(5.0 * 0.35 / 6.25, rel=0.05)  # kd δv / kp
    assert abs(_closed_loop(g, 0.0, -0.35)) < 0.005


def test_unstable_integral_gain_is_refused(tmp_path):
    data = {"base": str(__import__("companion.resources", fromlist=["config_path"]).config_path("companion.yaml")),
            "out_of_plane": {"lateral_ki_per_s3": 40.0}}  # kp kd = 31.25
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as e:
        load_companion_config(f)
    msg = str(e.value)
    assert "out_of_plane.lateral_ki_per_s3" in msg and "40" in msg and "31.25" in msg and str(f) in msg


def test_unknown_rate_source_is_refused():
    with pytest.raises(ValueError, match="lateral_rate_source"):
        LateralHold(dataclasses.replace(PD, lateral_rate_source="guess"))


# PX4 SIH's roll response, fitted from recorded flights (docs/sitl-px4.md, session 6): the roll-rate setpoint
# reaches the vehicle after a dead time and two lags (PX4's rate loop, SIH's 50 ms motors; the companion's roll
# rate setpoint led SIH's roll rate by 100 ms at 1 Hz), and PX4's position and attitude reach the companion
# about 20 ms late. Session 5's gains (kp 6.25, kd 5, ki 5: the bundled vehicle's PD plus integral) rang on it
# in every flight: roll +-0.3 rad, lateral +-0.07 m at 1 Hz.
SESSION5_PX4 = dataclasses.replace(PID, lateral_rate_source="positions", lateral_rate_filter_tau_s=0.1)


def _px4_loop(g: OutOfPlaneGains, lat0_m: float, v0_m_s: float, t_end_s: float = 20.0, dead_s: float = 0.04,
              lag1_s: float = 0.02, lag2_s: float = 0.04, meas_s: float = 0.02, sign: float = 1.0):
    """Lateral loop at 100 Hz through the product's hold (rate from positions), the roll following its rate
    setpoint through ``dead_s`` and two lags, the companion seeing lateral and roll ``meas_s`` late. Returns
    (max |lateral| over the flight, max |lateral| and max |roll| over its last 4 s)."""
    hold = LateralHold(g)
    dt = 0.001
    n_dead, n_meas = round(dead_s / dt), round(meas_s / dt)
    sp = [0.0] * (n_dead + 1)
    seen = [(lat0_m, v0_m_s, 0.0)] * (n_meas + 1)
    lat, v, roll, r1, r2, cmd = lat0_m, v0_m_s, 0.0, 0.0, 0.0, 0.0
    peak = tail_lat = tail_roll = 0.0
    for i in range(int(t_end_s / dt)):
        if i % 10 == 0:
            m_lat, m_v, m_roll = seen[0]
            c = out_of_plane_rates_held(g, hold, i, m_lat, m_v, (1, 0, 0, 0, math.cos(m_roll), math.sin(m_roll),
                                        0, -math.sin(m_roll), math.cos(m_roll)))
            cmd = sign * c.roll_rate_rad_s
        sp.append(cmd)
        r1 += dt / lag1_s * (sp.pop(0) - r1)
        r2 += dt / lag2_s * (r1 - r2)
        roll += r2 * dt
        v += 9.81 * math.sin(roll) * dt
        lat += v * dt
        seen.append((lat, v, roll))
        seen.pop(0)
        peak = max(peak, abs(lat))
        if i * dt > t_end_s - 4.0:
            tail_lat, tail_roll = max(tail_lat, abs(lat)), max(tail_roll, abs(roll))
    return peak, tail_lat, tail_roll


def _shipped_px4_gains() -> OutOfPlaneGains:
    from companion.resources import config_path

    return load_companion_config(config_path("companion_px4.yaml")).out_of_plane.gains


def test_px4_plant_reproduces_session5s_ring():
    # the plant above is what the flights showed: session 5's gains settle into a limit cycle at the roll clip
    # (a margin computed on the fitted response: phase -9 deg, gain 0.93), the shipped PX4 gains do not
    _, tail_lat, tail_roll = _px4_loop(SESSION5_PX4, 0.28, 0.0)
    assert tail_roll > 0.2 and tail_lat > 0.04
    # and it is the dead time that does it: without it the same gains settle
    assert _px4_loop(SESSION5_PX4, 0.28, 0.0, dead_s=0.0, meas_s=0.0)[2] < 0.01


def test_shipped_px4_gains_bring_it_back_without_ringing():
    g = _shipped_px4_gains()
    assert g.lateral_rate_source == "positions" and g.lateral_ki_per_s3 > 0.0
    for lat0, v0 in ((0.28, 0.0), (-0.28, 0.0), (0.2, 0.15), (-0.2, -0.15)):
        peak, tail_lat, tail_roll = _px4_loop(g, lat0, v0)
        # back to the plane and at rest: no limit cycle
        assert tail_lat < 0.01 and tail_roll < 0.01, (lat0, v0, tail_lat, tail_roll)
        # never further off than it started at rest; a drift away from the plane at the start carries on for
        # less than 0.3 s of it (0.04 m at 0.15 m/s: the price of a loop slow enough for PX4's dead time)
        assert peak <= abs(lat0) + 0.3 * abs(v0) + 1e-3, (lat0, v0, peak)
    # with 50 % more dead time than fitted it still settles (the margin is not on a knife's edge)
    assert _px4_loop(g, 0.28, 0.0, dead_s=0.06, meas_s=0.03)[2] < 0.01
    # a sign error in the roll it asks for runs away
    assert _px4_loop(g, 0.28, 0.0, t_end_s=6.0, sign=-1.0)[0] > 2.0
