"""The autopilot's thrust parameters against the companion's thrust map (pure: numbers in, a verdict out).

The companion sends a normalised thrust u and models the force as F = scale · c(u), c(u) = (1 − k) u + k u²
(``thrust_map``). Both autopilots linearise that demand in their mixers before it reaches the motors:

- ArduPilot: GUIDED with GUID_OPTIONS bit 3 hands SET_ATTITUDE_TARGET's thrust to the attitude controller's
  throttle (ArduCopter/mode_guided.cpp, ``set_throttle_out``), and the motors library inverts its motor model
  with ``MOT_THST_EXPO`` (libraries/AP_Motors/AP_Motors_Thrust_Linearization.cpp, ``thrust_to_actuator``).
  ``MOT_THST_HOVER`` is the hover demand on that linear scale (learnt in flight with MOT_HOVER_LEARN).
  ``ATC_ANGLE_BOOST`` (default 1) divides the demand by the cosine of the target tilt
  (AC_AttitudeControl_Multi.cpp, ``get_throttle_boosted``): the thrust flown is then not the thrust sent.
- PX4: ``THR_MDL_FAC`` is the same model, inverted by the control allocation; ``MPC_THR_HOVER`` the hover
  thrust on the normalised scale.

So, when the autopilot's factor e is positive, the force is already linear in u and the companion's own k must
be 0 (a positive k would bend the curve a second time). When e is 0 the autopilot passes u to the motors as it
is and the companion's k is its own model of the motors (nothing here can check it). In both cases the hover
demand the companion implies, c⁻¹(m g / scale), must agree with the autopilot's hover parameter: within the
hover estimator's prior (``initial_sigma_fraction``) when the companion corrects it in flight, within
:data:`HOVER_TOLERANCE_FIXED` when it does not (a fixed scale error is flown as a steady offset: scenario (a)
ends 0.86 m below its goal with a 26 % error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.estimation.hover import thrust_curve, thrust_curve_inverse

# parameter names per profile: (curve factor, hover thrust)
THRUST_PARAMS = {"ardupilot": ("MOT_THST_EXPO", "MOT_THST_HOVER"), "px4": ("THR_MDL_FAC", "MPC_THR_HOVER")}
ANGLE_BOOST_PARAM = "ATC_ANGLE_BOOST"  # ArduPilot only
HOVER_TOLERANCE_FIXED = 0.02  # relative hover mismatch allowed without the in-flight estimate
CURVE_ZERO = 1e-6  # factors at or below this are "linear"


# c(u) and its inverse: the hover estimator's (one formula for the companion's thrust map)
curve = thrust_curve
curve_inverse = thrust_curve_inverse


def implied_hover_thrust(scale_n: float, curve_factor: float, mass_kg: float, gravity_m_s2: float) -> float:
    """The normalised thrust u the companion expects to hold hover: c(u) = m g / scale."""
    return curve_inverse(min(1.0, mass_kg * gravity_m_s2 / scale_n), curve_factor)


@dataclass(frozen=True)
class ThrustVerdict:
    ok: bool
    kind: str  # "consistent" | "unchecked" | "curve" | "hover" | "angle_boost"
    message: str
    implied_hover: float
    hover_tolerance: float


def check_thrust_map(
    profile: str,
    params: dict[str, float],
    *,
    curve_factor: float,
    scale_n: float,
    mass_kg: float,
    gravity_m_s2: float,
    estimate_hover: bool,
    hover_sigma_fraction: float,
    config_name: str = "thrust_map",
) -> ThrustVerdict:
    """Compare the autopilot's thrust parameters (``params``: name -> value as read; missing names were not
    answered) with the companion's thrust map. ``ok`` False: refuse to fly with ``message``."""
    u_hover = implied_hover_thrust(scale_n, curve_factor, mass_kg, gravity_m_s2)
    tol = max(hover_sigma_fraction, HOVER_TOLERANCE_FIXED) if estimate_hover else HOVER_TOLERANCE_FIXED
    if profile not in THRUST_PARAMS:
        return ThrustVerdict(True, "unchecked", f"no thrust parameters known for profile {profile!r}", u_hover, tol)
    if profile == "ardupilot" and ANGLE_BOOST_PARAM in params and params[ANGLE_BOOST_PARAM] != 0.0:
        return ThrustVerdict(
            False, "angle_boost",
            f"ArduPilot: {ANGLE_BOOST_PARAM} = {params[ANGLE_BOOST_PARAM]:g}: the vehicle divides our thrust by the "
            f"cosine of its tilt, so the thrust flown is not the thrust sent; set it to 0 on the vehicle "
            f"(e.g. MAVProxy: param set {ANGLE_BOOST_PARAM} 0)", u_hover, tol)
    fac_name, hover_name = THRUST_PARAMS[profile]
    missing = [n for n in (fac_name, hover_name) if n not in params]
    e = params.get(fac_name)
    if e is not None and e > CURVE_ZERO and curve_factor > CURVE_ZERO:
        return ThrustVerdict(
            False, "curve",
            f"{config_name}.curve_factor = {curve_factor:g} but the autopilot linearises its thrust with "
            f"{fac_name} = {e:g}: the curve would be applied twice; set {config_name}.curve_factor to 0 "
            f"(allowed [0, 1]; 0 whenever {fac_name} > 0)", u_hover, tol)
    h = params.get(hover_name)
    if h is not None:
        if not (0.0 < h < 1.0) or not math.isfinite(h):
            return ThrustVerdict(False, "hover", f"{hover_name} = {h:g} is outside (0, 1): cannot check the thrust map",
                                 u_hover, tol)
        rel = abs(u_hover - h) / h
        if rel > tol:
            how = (f"within the hover estimator's prior ({tol:.0%}, hover_estimator.initial_sigma_fraction)"
                   if estimate_hover else f"within {tol:.0%} without thrust_map.estimate_hover")
            return ThrustVerdict(
                False, "hover",
                f"{config_name} implies a hover thrust of {u_hover:.4f} (curve_factor {curve_factor:g}, scale "
                f"{scale_n:.2f} N, mass {mass_kg:g} kg) but the autopilot's {hover_name} = {h:.4f} "
                f"({rel:.1%} apart; must agree {how}); set {config_name}.kind: hover with hover_thrust: {h:.4f}, "
                f"or correct the mass / max_thrust_n", u_hover, tol)
    if missing:
        return ThrustVerdict(True, "unchecked",
                             f"the autopilot did not answer PARAM_REQUEST_READ {', '.join(missing)}: thrust map "
                             f"only partly checked (implied hover thrust {u_hover:.4f})", u_hover, tol)
    return ThrustVerdict(True, "consistent",
                         f"thrust map consistent: {fac_name} = {e:g}, curve_factor {curve_factor:g}; {hover_name} = "
                         f"{h:.4f}, implied hover thrust {u_hover:.4f}", u_hover, tol)
