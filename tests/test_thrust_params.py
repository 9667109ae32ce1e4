"""Thrust-map consistency (issue 15): the autopilot's MOT_THST_EXPO / MOT_THST_HOVER (PX4 THR_MDL_FAC /
MPC_THR_HOVER, ArduPilot ATC_ANGLE_BOOST) against the companion's thrust map. Golden values by hand; the bundled
ArduPilot personality's mixer inverts its motor curve like ArduPilot's."""

from __future__ import annotations

import math

import pytest

from companion.mavlink.thrust_params import (
    HOVER_TOLERANCE_FIXED,
    check_thrust_map,
    curve,
    curve_inverse,
    implied_hover_thrust,
)
from sim_vehicle.autopilot import ardupilot_linearised_command, thrust_parameters
from sim_vehicle.physics3d import thrust_from_command

G = 9.81


def _check(profile, params, **kw):
    base = dict(curve_factor=0.0, scale_n=40.0, mass_kg=1.0, gravity_m_s2=G, estimate_hover=False,
                hover_sigma_fraction=0.3)
    base.update(kw)
    return check_thrust_map(profile, params, **base)


def test_implied_hover_thrust_golden_values():
    # linear: m g / scale = 9.81 / 40
    assert implied_hover_thrust(40.0, 0.0, 1.0, G) == pytest.approx(0.24525, abs=1e-12)
    # k = 0.3: 0.3 u^2 + 0.7 u - 0.24525 = 0 -> u = (-0.7 + sqrt(0.49 + 0.2943)) / 0.6 = 0.309097...
    u = implied_hover_thrust(40.0, 0.3, 1.0, G)
    assert u == pytest.approx((-0.7 + math.sqrt(0.49 + 4 * 0.3 * 0.24525)) / 0.6, abs=1e-12)
    assert u == pytest.approx(0.30935, abs=1e-5)
    # ArduCopter SITL quad: 3 kg, 75.4 N -> 0.3903 (MOT_THST_HOVER 0.39 in copter.parm)
    assert implied_hover_thrust(75.4, 0.0, 3.0, G) == pytest.approx(0.39032, abs=1e-5)
    # a stronger curve needs a larger command for the same force (sign of k)
    assert implied_hover_thrust(40.0, 0.6, 1.0, G) > u


@pytest.mark.parametrize("k", [0.0, 0.3, 0.65, 1.0])
def test_curve_inverse_is_the_inverse(k):
    for c in (0.0, 0.01, 0.24525, 0.5, 0.99, 1.0):
        assert curve(curve_inverse(c, k), k) == pytest.approx(c, abs=1e-12)


def test_consistent_parameters_pass_and_name_both_values():
    v = _check("ardupilot", {"MOT_THST_EXPO": 0.3, "MOT_THST_HOVER": 0.2453, "ATC_ANGLE_BOOST": 0.0})
    assert v.ok and v.kind == "consistent"
    assert "MOT_THST_EXPO = 0.3" in v.message and "MOT_THST_HOVER = 0.2453" in v.message


def test_a_curve_applied_twice_is_refused_naming_both_values():
    # companion_3d.yaml's k = 0.3 against an autopilot that already linearises with MOT_THST_EXPO 0.65
    v = _check("ardupilot", {"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.309}, curve_factor=0.3,
               scale_n=1.0 * G / curve(0.31, 0.3))
    assert not v.ok and v.kind == "curve"
    assert "curve_factor = 0.3" in v.message and "MOT_THST_EXPO = 0.65" in v.message and "set thrust_map.curve_factor to 0" in v.message
    # PX4 the same with THR_MDL_FAC
    v = _check("px4", {"THR_MDL_FAC": 0.25, "MPC_THR_HOVER": 0.309}, curve_factor=0.3,
               scale_n=1.0 * G / curve(0.31, 0.3))
    assert not v.ok and "THR_MDL_FAC = 0.25" in v.message


def test_a_companion_curve_is_allowed_where_the_autopilot_passes_thrust_through():
    v = _check("px4", {"THR_MDL_FAC": 0.0, "MPC_THR_HOVER": 0.3093}, curve_factor=0.3, scale_n=40.0)
    assert v.ok and v.kind == "consistent"


def test_the_readme_demo_mismatch_is_refused_without_the_estimate():
    """The demo's old situation: the companion's linear 40 N map (hover 0.2453) against a vehicle that hovers at
    0.3093: 20.7 % apart -> refused, naming both values and what to set."""
    v = _check("px4", {"THR_MDL_FAC": 0.0, "MPC_THR_HOVER": 0.3093})
    assert not v.ok and v.kind == "hover"
    assert "hover thrust of 0.2453" in v.message and "MPC_THR_HOVER = 0.3093" in v.message
    assert "20.7% apart" in v.message and "hover_thrust: 0.3093" in v.message


def test_hover_tolerance_follows_the_estimator_prior():
    p = {"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.39, "ATC_ANGLE_BOOST": 0.0}
    s35 = 3.0 * G / 0.35  # configured hover 0.35: 10.3 % below 0.39
    assert _check("ardupilot", p, scale_n=s35, mass_kg=3.0, estimate_hover=True).ok
    v = _check("ardupilot", p, scale_n=s35, mass_kg=3.0, estimate_hover=False)
    assert not v.ok and v.hover_tolerance == HOVER_TOLERANCE_FIXED
    v = _check("ardupilot", p, scale_n=s35, mass_kg=3.0, estimate_hover=True, hover_sigma_fraction=0.05)
    assert not v.ok and "hover_estimator.initial_sigma_fraction" in v.message
    # just inside / just outside the fixed 2 %
    assert _check("ardupilot", p, scale_n=3.0 * G / (0.39 * 1.019), mass_kg=3.0).ok
    assert not _check("ardupilot", p, scale_n=3.0 * G / (0.39 * 1.021), mass_kg=3.0).ok


def test_angle_boost_is_refused_with_what_to_set():
    v = _check("ardupilot", {"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.24525, "ATC_ANGLE_BOOST": 1.0})
    assert not v.ok and v.kind == "angle_boost" and "param set ATC_ANGLE_BOOST 0" in v.message


def test_unanswered_parameters_are_reported_not_refused():
    v = _check("ardupilot", {})
    assert v.ok and v.kind == "unchecked" and "MOT_THST_EXPO" in v.message and "MOT_THST_HOVER" in v.message
    assert _check("ardupilot", {"MOT_THST_HOVER": 1.5}).ok is False  # out of (0, 1): not a value to trust


# ---------------------------------------------------------------------------- the bundled vehicle's side
def test_personality_mixer_makes_force_proportional_to_the_thrust_demand():
    for k in (0.0, 0.3, 0.65):
        for u in (0.0, 0.1, 0.2453, 0.5, 0.9, 1.0):
            assert thrust_from_command(ardupilot_linearised_command(u, k), 40.0, k) == pytest.approx(40.0 * u, abs=1e-9)
    assert ardupilot_linearised_command(0.2453, 0.3) > 0.2453  # the motor command is above the demand (k > 0)


def test_personality_publishes_parameters_in_their_autopilot_meaning():
    ap = dict(thrust_parameters(True, 1.0, G, 40.0, 0.3))
    assert ap == {"MOT_THST_HOVER": pytest.approx(0.24525), "MOT_THST_EXPO": 0.3, "ATC_ANGLE_BOOST": 0.0}
    px = dict(thrust_parameters(False, 1.0, G, 40.0, 0.3))
    assert px["THR_MDL_FAC"] == 0.0 and px["MPC_THR_HOVER"] == pytest.approx(0.30935, abs=1e-5)
    # the companion's shipped configs fit them
    assert _check("ardupilot", ap).ok  # config/companion.yaml: linear 40 N
    assert _check("px4", px, curve_factor=0.3, scale_n=1.0 * G / curve(0.31, 0.3), estimate_hover=True).ok  # companion_3d


# ---------------------------------------------------------------------------- the session's side
class _Params:
    """Stands in for OffboardSession.read_param: answers from a table, None for a name it does not know."""

    def __init__(self, table):
        self.table, self.asked = table, []

    def read_param(self, name):
        self.asked.append(name)
        return (self.table[name], 9) if name in self.table else None


def _session_check(table, profile="ardupilot", **kw):
    from companion.mavlink.session import check_thrust_params

    base = dict(curve_factor=0.0, scale_n=40.0, mass_kg=1.0, gravity_m_s2=G, estimate_hover=False,
                hover_sigma_fraction=0.3)
    base.update(kw)
    s = _Params(table)
    return s, check_thrust_params(s, profile, **base)


def test_session_reads_the_profiles_names_and_maps_refusals_to_exit_codes():
    from companion.exit_codes import ExitCode
    from companion.mavlink.session import SessionError

    s, got = _session_check({"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.24525, "ATC_ANGLE_BOOST": 0.0})
    assert s.asked == ["MOT_THST_EXPO", "MOT_THST_HOVER", "ATC_ANGLE_BOOST"] and got["MOT_THST_EXPO"] == 0.65
    s, got = _session_check({"THR_MDL_FAC": 0.0, "MPC_THR_HOVER": 0.24525}, profile="px4")
    assert s.asked == ["THR_MDL_FAC", "MPC_THR_HOVER"]
    with pytest.raises(SessionError) as e:  # the companion's configuration does not fit: 3
        _session_check({"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.24525}, curve_factor=0.3)
    assert e.value.code == ExitCode.CONFIG
    with pytest.raises(SessionError) as e:  # a vehicle setting must change: 5, like GUID_OPTIONS
        _session_check({"MOT_THST_EXPO": 0.65, "MOT_THST_HOVER": 0.24525, "ATC_ANGLE_BOOST": 1.0})
    assert e.value.code == ExitCode.REFUSED
    s, got = _session_check({})  # nothing answered: flown, with a warning (the check could not run)
    assert got == {}
