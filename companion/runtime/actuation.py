"""From the controller's (F, M) to one SET_ATTITUDE_TARGET: the rate-loop inverse, the thrust map, the
out-of-plane hold, and the input the estimator then predicts with.

The rate-loop inverse (companion/runtime/setpoint.py) integrates the vehicle's rate loop over the time the
setpoint is held, which is the *answer interval*: one control period when every ATTITUDE is answered, more
when the loop answers only the newest of several (it fell behind) or the vehicle pipelines a period. The
interval used is the one between the last two answered ATTITUDE timestamps (vehicle time), in whole periods,
between 1 and :data:`MAX_INTERVAL_PERIODS`: the best forecast of how long this setpoint will be held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.outofplane import LateralHold, out_of_plane_rates_axes, out_of_plane_rates_held, tilt_compensation
from companion.estimation.hover import HoverThrustEstimator, thrust_curve_inverse
from companion.mavlink.telemetry import AttitudeSample, PositionSample
from companion.runtime.setpoint import RateLoopInverse, ThrustMapper

MAX_INTERVAL_PERIODS = 4  # a longer gap is not a rate: the next answer is expected one period on


@dataclass(frozen=True)
class Actuation:
    """One setpoint and what it means for the vehicle."""

    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    thrust: float  # normalised, [0, 1]
    clipped: bool
    tilt: float  # thrust scaled by this for the out-of-plane tilt
    interval_periods: int  # the hold time the rate-loop inverse assumed


class Actuator:
    def __init__(self, inertia_kg_m2: float, tau_s: float, period_s: float, max_moment_nm: float,
                 thrust: ThrustMapper, hover: HoverThrustEstimator | None, oop, mass_kg: float,
                 gravity_m_s2: float, max_rate_step_rad_s: float = math.inf) -> None:
        self.period_s = period_s
        self.inverses = {k: RateLoopInverse(inertia_kg_m2, tau_s, k * period_s, max_moment_nm, max_rate_step_rad_s)
                         for k in range(1, MAX_INTERVAL_PERIODS + 1)}
        self.thrust = thrust
        self.hover = hover
        self.oop = oop
        # integral action / rate from positions on the lateral axis (px4); None: the PD law on what is reported
        self.lateral_hold = (LateralHold(oop) if oop is not None and (oop.lateral_ki_per_s3 > 0.0
                             or oop.lateral_rate_source != "reported") else None)
        self.mass_kg = mass_kg
        self.gravity_m_s2 = gravity_m_s2
        self.intervals = {k: 0 for k in self.inverses}  # how many setpoints assumed each interval

    @property
    def rate_inverse(self) -> RateLoopInverse:
        """The one-period inverse (every ATTITUDE answered; lockstep)."""
        return self.inverses[1]

    def moment_envelope_nm(self, interval_periods: int) -> float:
        """The largest |M| the rate-loop inverse can ask for over this hold time (its rate step bound; M_max
        without one): the QP's M_max must not exceed it."""
        return self.inverses[interval_periods].moment_envelope_nm

    def interval_periods(self, interval_ms: int | None, period_ms: int) -> int:
        if interval_ms is None or interval_ms <= 0:
            return 1
        return max(1, min(MAX_INTERVAL_PERIODS, round(interval_ms / period_ms)))

    def command(self, thrust_n: float, moment_nm: float, body_pitch_rate_rad_s: float, sample: AttitudeSample,
                pos: PositionSample | None, interval_periods: int) -> Actuation:
        inv = self.inverses[interval_periods]
        q_sp = inv.pitch_rate_setpoint(body_pitch_rate_rad_s, moment_nm)
        p_sp = r_sp = 0.0
        tilt = 1.0
        if self.oop is not None and pos is not None:
            if self.lateral_hold is None:
                cmd = out_of_plane_rates_axes(self.oop, pos.lateral_m, pos.lateral_rate_m_s, sample.body_axes)
            else:
                cmd = out_of_plane_rates_held(self.oop, self.lateral_hold, pos.time_boot_ms, pos.lateral_m,
                                              pos.lateral_rate_m_s, sample.body_axes)
            p_sp, r_sp = cmd.roll_rate_rad_s, cmd.yaw_rate_rad_s
            tilt = tilt_compensation(sample.thrust_lateral, self.oop.max_tilt_compensation)
        u, clipped = self.thrust.normalised(thrust_n * tilt)
        self.intervals[interval_periods] += 1
        return Actuation(p_sp, q_sp, r_sp, u, clipped, tilt, interval_periods)

    def applied_input(self, a: Actuation, body_pitch_rate_rad_s: float) -> tuple[float, float]:
        """(F, M) the vehicle applies for this setpoint: the clipped thrust's in-plane part, and the rate loop's
        mean moment over the interval the inverse assumed."""
        inv = self.inverses[a.interval_periods]
        return (self.thrust.force_n(a.thrust) / a.tilt,
                inv.mean_moment_nm(body_pitch_rate_rad_s, a.pitch_rate_rad_s))

    def neutral_thrust(self, hover_thrust_n: float) -> float:
        return self.thrust.normalised(hover_thrust_n)[0]

    def hover_thrust_of(self, scale_n: float) -> float:
        return thrust_curve_inverse(min(1.0, self.mass_kg * self.gravity_m_s2 / scale_n), self.thrust.curve_factor)
