"""The autopilot emulation: PX4 or ArduCopter modes and arming, the offboard/guided rules and failsafe,
hold, land and (ArduPilot) the GUIDED levelling and climb-rate thrust.

Pure logic on vehicle time (seconds since boot): no sockets, no clock. The server feeds it commands and
setpoints and drains its outbox (STATUSTEXT lines) and its ``changed`` flag (send a HEARTBEAT now).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from sim_vehicle.config import AirframeConfig, AutopilotConfig
from sim_vehicle.frames import wrap_angle_rad

log = logging.getLogger("sim_vehicle.autopilot")

# PX4 custom mode encoding: custom_mode = main << 16 | sub << 24
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_AUTO_LOITER, PX4_AUTO_LAND = 3, 6

MODE_HOLD = "HOLD"  # AUTO.LOITER
MODE_LAND = "LAND"  # AUTO.LAND
MODE_OFFBOARD = "OFFBOARD"
MODES = {MODE_HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER), MODE_LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND),
         MODE_OFFBOARD: (PX4_MAIN_OFFBOARD, 0)}
_BY_MAIN_SUB = {v: k for k, v in MODES.items()}

# MAV_RESULT
RESULT_ACCEPTED, RESULT_TEMPORARILY_REJECTED, RESULT_DENIED, RESULT_UNSUPPORTED, RESULT_FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6

FORCE_DISARM_MAGIC = 21196.0


# ArduCopter mode numbers (custom_mode) and the internal mode each one is flown as
AP_STABILIZE, AP_GUIDED, AP_LOITER, AP_LAND, AP_BRAKE, AP_GUIDED_NOGPS = 0, 4, 5, 9, 17, 20
ARDUPILOT_MODES = {AP_STABILIZE: MODE_HOLD, AP_GUIDED: MODE_OFFBOARD, AP_LOITER: MODE_HOLD, AP_LAND: MODE_LAND,
                   AP_BRAKE: MODE_HOLD, AP_GUIDED_NOGPS: MODE_OFFBOARD}
ARDUPILOT_MODE_NAMES = {AP_STABILIZE: "STABILIZE", AP_GUIDED: "GUIDED", AP_LOITER: "LOITER", AP_LAND: "LAND",
                        AP_BRAKE: "BRAKE", AP_GUIDED_NOGPS: "GUIDED_NOGPS"}
_AP_DEFAULT_NUMBER = {MODE_HOLD: AP_LOITER, MODE_LAND: AP_LAND, MODE_OFFBOARD: AP_GUIDED}
GUID_OPTIONS_THRUST_IS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
AP_CLIMB_RATE_MAX_M_S = 2.5  # thrust 0 / 0.5 / 1 as a climb rate: −2.5 / 0 / +2.5 m/s (PILOT_SPEED_UP/DN)


def px4_custom_mode(mode: str) -> int:
    main, sub = MODES[mode]
    return (main << 16) | (sub << 24)


def mode_from_px4(main: int, sub: int) -> str | None:
    """The emulated mode for a PX4 (main, sub) pair, or None if this vehicle does not offer it."""
    if main == PX4_MAIN_OFFBOARD:
        return MODE_OFFBOARD
    return _BY_MAIN_SUB.get((main, sub))


def mode_from_custom(custom_mode: int) -> str | None:
    return mode_from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


@dataclass
class Setpoint:
    thrust: float  # normalised [0, 1]
    pitch_rate_rad_s: float  # FRD body rate (nose-up positive)
    roll_rate_rad_s: float = 0.0  # FRD (right wing down positive); used by the 3D vehicle only
    yaw_rate_rad_s: float = 0.0  # FRD (nose to the right positive); used by the 3D vehicle only


class Autopilot:
    """Modes, arming, offboard signal and failsafes; the hold and land controllers."""

    def __init__(self, cfg: AutopilotConfig, airframe: AirframeConfig, *, refuse_arm: bool = False,
                 refuse_mode: bool = False, actuator_delay_s: float = 0.0) -> None:
        self.cfg = cfg
        self.af = airframe
        self.refuse_arm = refuse_arm
        self.refuse_mode = refuse_mode
        self.delay_s = actuator_delay_s
        self.ardupilot = cfg.profile == "ardupilot"
        self.ap_mode_number = AP_LOITER  # the ArduCopter mode shown in HEARTBEAT (ardupilot profile)
        self.guid_options = int(cfg.ardupilot_guid_options)  # GUID_OPTIONS, settable over PARAM_SET
        self.guid_timeout_s = float(cfg.ardupilot_guid_timeout_s)  # GUID_TIMEOUT
        self.levelling = False  # ardupilot: GUIDED without a recent setpoint levels the vehicle
        self.mode = MODE_HOLD
        self.armed = False
        self.mission_started = False
        self.mission_start_pending = False  # set when OFFBOARD is entered for the first time
        self.changed = True  # a HEARTBEAT is due now
        self.outbox: list[tuple[int, str]] = []
        self.mode_changes = 0
        self.failsafes = 0
        self.rejected_setpoints = 0
        self.accepted_setpoints = 0
        self.last_setpoint_t_s: float | None = None
        self._failsafe_land_at_s: float | None = None
        self._landed_since_s: float | None = None
        self._pending: deque[tuple[float, Setpoint]] = deque()
        self._active = Setpoint(0.0, 0.0)
        self._hold_target: tuple[float, float] | None = None

    # ---------------------------------------------------------------- notices
    def say(self, severity: int, text: str) -> None:
        self.outbox.append((severity, text[:50]))
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%s", text)

    def _set_mode(self, mode: str, t_s: float, reason: str, ap_number: int | None = None) -> None:
        if self.ardupilot:
            number = _AP_DEFAULT_NUMBER[mode] if ap_number is None else ap_number
            if number != self.ap_mode_number and mode == self.mode:
                log.info("mode %s -> %s at t_boot %.3f s (%s)", ARDUPILOT_MODE_NAMES[self.ap_mode_number],
                         ARDUPILOT_MODE_NAMES[number], t_s, reason)
                self.ap_mode_number = number
                self.mode_changes += 1
                self.changed = True
                return
            self.ap_mode_number = number
        if mode == self.mode:
            return
        log.info("mode %s -> %s at t_boot %.3f s (%s)", self.mode, mode, t_s, reason)
        self.mode = mode
        self.mode_changes += 1
        self.changed = True
        self._hold_target = None
        if mode != MODE_HOLD:
            self._failsafe_land_at_s = None
        if mode == MODE_OFFBOARD and not self.mission_started:
            self.mission_start_pending = True

    def _set_armed(self, armed: bool, t_s: float, reason: str) -> None:
        if armed == self.armed:
            return
        log.info("%s at t_boot %.3f s (%s)", "armed" if armed else "disarmed", t_s, reason)
        self.armed = armed
        self.changed = True
        self._landed_since_s = None

    # ---------------------------------------------------------------- offboard signal
    def signal_present(self, t_s: float) -> bool:
        t = self.last_setpoint_t_s
        return t is not None and (t_s - t) <= self.cfg.offboard_loss_timeout_s

    def setpoint(self, t_s: float, roll_rate: float, pitch_rate: float, yaw_rate: float, thrust: float,
                 type_mask: int) -> bool:
        """A SET_ATTITUDE_TARGET addressed to us. Refused (and counted) unless finite and in range."""
        lim = self.cfg.max_body_rate_rad_s
        ok = (
            type_mask == 128
            and all(isinstance(v, float) and math.isfinite(v) for v in (roll_rate, pitch_rate, yaw_rate, thrust))
            and 0.0 <= thrust <= 1.0
            and abs(roll_rate) <= lim and abs(pitch_rate) <= lim and abs(yaw_rate) <= lim
        )
        if not ok:
            self.rejected_setpoints += 1
            if self.rejected_setpoints <= 5 or self.rejected_setpoints % 1000 == 0:
                log.warning("setpoint refused (%d so far): type_mask=%r rates=(%r, %r, %r) thrust=%r",
                            self.rejected_setpoints, type_mask, roll_rate, pitch_rate, yaw_rate, thrust)
            return False
        self.accepted_setpoints += 1
        self.last_setpoint_t_s = t_s
        sp = Setpoint(thrust, pitch_rate, roll_rate, yaw_rate)
        if self.delay_s > 0.0:
            self._pending.append((t_s + self.delay_s, sp))
        else:
            self._active = sp
        return True

    def offboard_setpoint_at(self, t_s: float) -> Setpoint:
        """The offboard setpoint in effect at t_s (after the actuator delay)."""
        pend = self._pending
        while pend and pend[0][0] <= t_s + 1e-12:
            self._active = pend.popleft()[1]
        return self._active

    # ---------------------------------------------------------------- commands
    def command_arm(self, arm: bool, force: bool, t_s: float, on_ground: bool) -> int:
        if arm:
            if self.armed:
                return RESULT_ACCEPTED
            if self.refuse_arm:
                self.say(SEV_CRITICAL, "Arming denied: injected fault refuse_arm")
                return RESULT_DENIED
            self._set_armed(True, t_s, "command")
            self.say(SEV_INFO, "Armed by external command")
            return RESULT_ACCEPTED
        if not self.armed:
            return RESULT_ACCEPTED
        if self.mission_started and not on_ground and not force:
            self.say(SEV_CRITICAL, "Disarming denied: not landed")
            return RESULT_DENIED
        self._set_armed(False, t_s, "command" + (" (forced)" if force else ""))
        self.say(SEV_INFO, "Disarmed by external command")
        return RESULT_ACCEPTED

    def command_mode(self, mode: str | None, t_s: float) -> int:
        if mode is None:
            self.say(SEV_CRITICAL, "Mode change denied: mode not available")
            return RESULT_DENIED
        if mode == self.mode:
            return RESULT_ACCEPTED
        if mode == MODE_OFFBOARD:
            if self.refuse_mode:
                self.say(SEV_CRITICAL, "Mode change denied: injected fault refuse_mode")
                return RESULT_DENIED
            if not self.signal_present(t_s):
                self.say(SEV_CRITICAL, "Switching to Offboard is currently not available")
                return RESULT_TEMPORARILY_REJECTED
        self._set_mode(mode, t_s, "command")
        return RESULT_ACCEPTED

    def command_mode_ardupilot(self, number: int, t_s: float) -> int:
        """ArduCopter: DO_SET_MODE param2 / SET_MODE custom_mode is the mode number. GUIDED needs no setpoint
        stream (ArduPilot's rule); unknown numbers are refused."""
        mode = ARDUPILOT_MODES.get(number)
        if mode is None:
            self.say(SEV_CRITICAL, f"Mode change to {number} failed: unknown mode")
            return RESULT_DENIED
        if mode == MODE_OFFBOARD and self.refuse_mode and self.mode != MODE_OFFBOARD:
            self.say(SEV_CRITICAL, "Mode change denied: injected fault refuse_mode")
            return RESULT_DENIED
        self._set_mode(mode, t_s, "command", ap_number=number)
        return RESULT_ACCEPTED

    def thrust_is_thrust(self) -> bool:
        """PX4 always; ArduPilot only with GUID_OPTIONS bit 3 (else the thrust field is a climb rate)."""
        return not self.ardupilot or bool(self.guid_options & GUID_OPTIONS_THRUST_IS_THRUST)

    def guided_levelling(self, t_s: float) -> bool:
        """ArduPilot in GUIDED: level (zero rates, level attitude, zero climb) before any setpoint or when none
        came for GUID_TIMEOUT. Says so once per episode."""
        if not (self.ardupilot and self.mode == MODE_OFFBOARD):
            self.levelling = False
            return False
        t = self.last_setpoint_t_s
        lev = t is None or (t_s - t) > self.guid_timeout_s
        if lev and not self.levelling:
            self.say(SEV_WARNING, "GUIDED: no attitude target, levelling")
        self.levelling = lev
        return lev

    def command_land(self, t_s: float) -> int:
        self._set_mode(MODE_LAND, t_s, "NAV_LAND")
        return RESULT_ACCEPTED

    # ---------------------------------------------------------------- once per control period
    def update(self, t_s: float, on_ground: bool) -> None:
        """Offboard-loss failsafe, failsafe hold → land, landing detection and auto-disarm. ArduPilot has
        no offboard-loss failsafe: GUIDED levels after GUID_TIMEOUT instead (:meth:`guided_levelling`)."""
        if self.mode == MODE_OFFBOARD and not self.ardupilot and not self.signal_present(t_s):
            self.failsafes += 1
            self._set_mode(MODE_HOLD, t_s, "offboard signal lost")
            self._failsafe_land_at_s = t_s + self.cfg.failsafe_hold_s
            self.say(SEV_CRITICAL, f"Failsafe: offboard lost, hold, land in {self.cfg.failsafe_hold_s:g} s")
        if self.mode == MODE_HOLD and self._failsafe_land_at_s is not None and t_s >= self._failsafe_land_at_s:
            self._failsafe_land_at_s = None
            self._set_mode(MODE_LAND, t_s, "failsafe")
            self.say(SEV_CRITICAL, "Failsafe: landing")
        if self.armed and self.mission_started and on_ground and self.mode != MODE_OFFBOARD:
            if self._landed_since_s is None:
                self._landed_since_s = t_s
                self.say(SEV_INFO, "Landing detected")
            elif t_s - self._landed_since_s >= self.cfg.disarm_after_land_s:
                self._set_armed(False, t_s, "auto-disarm after landing")
                self.say(SEV_INFO, "Disarmed by auto preflight disarming")
        else:
            self._landed_since_s = None

    def hold_or_land_command(self, state: tuple[float, ...], on_ground: bool) -> Setpoint:
        """The autopilot's own controller for HOLD (position hold) and LAND (descend at land speed)."""
        x, y, th, vx, vy, w = state
        if self._hold_target is None:
            self._hold_target = (x, y)
        xh, yh = self._hold_target
        c = self.cfg
        m, g, fmax = self.af.mass_kg, self.af.gravity_m_s2, self.af.thrust_max_n
        if self.mode == MODE_LAND and on_ground:
            return Setpoint(0.0, 0.0)
        ax = c.hold_kp_per_s2 * (xh - x) - c.hold_kd_per_s * vx
        if self.mode == MODE_LAND:
            ay = c.hold_kd_per_s * (-c.land_speed_m_s - vy)
        else:
            ay = c.hold_kp_per_s2 * (yh - y) - c.hold_kd_per_s * vy
        tx, ty = m * ax, m * (ay + g)
        ty = max(ty, 0.1 * m * g)
        tilt = math.atan2(tx, ty)
        tilt = max(-c.max_tilt_rad, min(c.max_tilt_rad, tilt))
        f = tx * math.sin(th) + ty * math.cos(th)
        thrust = min(max(f / fmax, 0.0), 1.0)
        err = wrap_angle_rad(tilt - th)
        theta_rate = c.attitude_gain_per_s * err
        q_sp = -theta_rate
        lim = c.max_body_rate_rad_s
        q_sp = max(-lim, min(lim, q_sp))
        return Setpoint(thrust, q_sp)


# ------------------------------------------------------------------------------------ own controllers
def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


def climb_rate_demand(thrust: float) -> float:
    """ArduPilot without GUID_OPTIONS bit 3: thrust 0.5 holds altitude, 0 / 1 are ∓2.5 m/s (up positive)."""
    return (thrust - 0.5) * 2.0 * AP_CLIMB_RATE_MAX_M_S


def vertical_thrust_n(cfg: AutopilotConfig, af: AirframeConfig, vz_sp_up_m_s: float, vy_up_m_s: float,
                      up_of_thrust: float) -> float:
    """The vertical velocity loop: F so that the thrust's vertical part gives m (g + k_d (v_sp − v))."""
    m, g = af.mass_kg, af.gravity_m_s2
    t_up = max(m * (g + cfg.hold_kd_per_s * (vz_sp_up_m_s - vy_up_m_s)), 0.0)
    return t_up / max(up_of_thrust, 0.3)


def level_planar(cfg: AutopilotConfig, af: AirframeConfig, state: tuple[float, ...]) -> tuple[float, float]:
    """Planar levelling (ArduPilot GUIDED without setpoints): (thrust in N, body pitch-rate setpoint)."""
    _, _, th, _, vy, _ = state
    f = vertical_thrust_n(cfg, af, 0.0, vy, math.cos(th))
    q_sp = _clip(-cfg.attitude_gain_per_s * wrap_angle_rad(0.0 - th), cfg.max_body_rate_rad_s)
    return f, q_sp


@dataclass(frozen=True)
class State3D:
    """What the 3D controllers need, in the plane's frame: in-plane x, y and their rates, the lateral
    offset from the plane and its rate, ZYX Euler angles, and the thrust direction (along u, along e, up)."""

    x: float
    y: float
    vx: float
    vy: float
    lateral: float
    v_lateral: float
    roll: float
    pitch: float
    yaw: float
    thrust_dir: tuple[float, float, float]


def attitude_rates_3d(cfg: AutopilotConfig, s: State3D, roll_d: float, pitch_d: float, yaw_d: float | None
                      ) -> tuple[float, float, float]:
    """(p, q, r) setpoints toward the attitude (roll_d, pitch_d, yaw_d); yaw_d None: no yaw rate."""
    k, lim = cfg.attitude_gain_per_s, cfg.max_body_rate_rad_s
    p = _clip(k * wrap_angle_rad(roll_d - s.roll), lim)
    q = _clip(k * wrap_angle_rad(pitch_d - s.pitch), lim)
    r = 0.0 if yaw_d is None else _clip(k * wrap_angle_rad(yaw_d - s.yaw), lim)
    return p, q, r


def hold_3d(cfg: AutopilotConfig, af: AirframeConfig, s: State3D, target: tuple[float, float], landing: bool,
            heading_rad: float) -> tuple[float, tuple[float, float, float]]:
    """HOLD / LAND in 3D: hold x (and y, or descend), come back to the plane, roll level, yaw at the heading.

    Returns (thrust in N, (p, q, r) setpoints). The desired thrust vector (along u, along e, up) gives the
    attitude: thrust direction = (−cos φ sin θ, sin φ, cos φ cos θ) in the heading frame (FRD, ZYX)."""
    m, g = af.mass_kg, af.gravity_m_s2
    xh, yh = target
    a_u = cfg.hold_kp_per_s2 * (xh - s.x) - cfg.hold_kd_per_s * s.vx
    a_e = cfg.hold_kp_per_s2 * (0.0 - s.lateral) - cfg.hold_kd_per_s * s.v_lateral
    if landing:
        a_up = cfg.hold_kd_per_s * (-cfg.land_speed_m_s - s.vy)
    else:
        a_up = cfg.hold_kp_per_s2 * (yh - s.y) - cfg.hold_kd_per_s * s.vy
    t_u, t_e, t_up = m * a_u, m * a_e, max(m * (a_up + g), 0.1 * m * g)
    tilt = cfg.max_tilt_rad
    pitch_d = max(-tilt, min(tilt, math.atan2(-t_u, t_up)))
    roll_d = max(-tilt, min(tilt, math.atan2(t_e, math.hypot(t_u, t_up))))
    du, de, dup = s.thrust_dir
    f = max(t_u * du + t_e * de + t_up * dup, 0.0)
    return f, attitude_rates_3d(cfg, s, roll_d, pitch_d, heading_rad)


def level_3d(cfg: AutopilotConfig, af: AirframeConfig, s: State3D) -> tuple[float, tuple[float, float, float]]:
    """ArduPilot GUIDED levelling: zero rates, level attitude (roll = pitch = 0, yaw rate 0), zero climb."""
    f = vertical_thrust_n(cfg, af, 0.0, s.vy, s.thrust_dir[2])
    return f, attitude_rates_3d(cfg, s, 0.0, 0.0, None)


# ------------------------------------------------------------------------------------ thrust linearisation
def ardupilot_linearised_command(thrust: float, curve_k: float) -> float:
    """ArduCopter's mixer: the motor command for a thrust demand in [0, 1] (GUIDED with GUID_OPTIONS bit 3 passes
    SET_ATTITUDE_TARGET's thrust to it). It inverts its own motor model c(a) = (1 − e) a + e a² with
    e = MOT_THST_EXPO (AP_Motors_Thrust_Linearization.cpp thrust_to_actuator / apply_thrust_curve_and_volt_scaling),
    so that thrust demand and force are proportional when e matches the motors. Here e is the vehicle's own
    curve (``dynamics_3d.thrust_curve_factor``): c(returned) = thrust."""
    c = 1.0 if thrust > 1.0 else (0.0 if thrust < 0.0 else thrust)
    if curve_k <= 1e-12:
        return c
    return (-(1.0 - curve_k) + math.sqrt((1.0 - curve_k) ** 2 + 4.0 * curve_k * c)) / (2.0 * curve_k)


def thrust_parameters(ardupilot: bool, mass_kg: float, gravity_m_s2: float, thrust_max_n: float,
                      curve_k: float) -> list[tuple[str, float]]:
    """The read-only thrust parameters the personality publishes, with the meaning their autopilot gives them.

    ArduPilot linearises the thrust demand (:func:`ardupilot_linearised_command`), so MOT_THST_EXPO is the motor
    curve it inverts and MOT_THST_HOVER the hover demand on the linear scale: m g / F_max. ATC_ANGLE_BOOST is 0:
    the thrust demand is not divided by the cosine of the tilt. The PX4 personality passes the thrust setpoint
    to the motors as it is (no THR_MDL_FAC linearisation: THR_MDL_FAC = 0), so MPC_THR_HOVER is the command
    that hovers under the motors' own curve."""
    ratio = min(max(mass_kg * gravity_m_s2 / thrust_max_n, 0.0), 1.0)
    if ardupilot:
        return [("MOT_THST_HOVER", ratio), ("MOT_THST_EXPO", curve_k), ("ATC_ANGLE_BOOST", 0.0)]
    return [("MPC_THR_HOVER", ardupilot_linearised_command(ratio, curve_k)), ("THR_MDL_FAC", 0.0)]
