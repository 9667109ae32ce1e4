"""``config/companion.yaml``: link, estimator, rate loop, thrust map, session and watchdog settings.

Every parameter is declared once below (default, bounds, unit, description: :mod:`companion.config.declare`);
the loader validates a file against the declarations, so that every error names the file, the line, the key,
the value and the allowed range, and unknown keys are errors. Keys without a default are required in a
complete file; an override file (``base: companion.yaml``) holds only the keys that differ.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable

from companion.resources import config_path
from companion.config.declare import INTERNAL, ConfigError, Param, Schema, declare, internal, param, section
from companion.control.outofplane import OutOfPlaneGains
from companion.estimation.hover import thrust_curve

DEFAULT_COMPANION_CONFIG = config_path("companion.yaml")
POS = dict(gt=0.0)  # (0, inf)


@dataclass(frozen=True)
class LinkSettings:
    connect: str = param(doc="pymavlink connection string; --connect overrides it")
    source_system: int = param(ge=1, le=255, doc="our MAVLink system id (the companion shares the vehicle's)")
    source_component: int = param(ge=1, le=255, doc="our component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)")
    target_system: int = param(ge=1, le=255, doc="telemetry is accepted only from this system ...")
    target_component: int = param(ge=1, le=255, doc="... and component")
    heartbeat_rate_hz: float = param(1.0, ge=0.2, le=10.0, unit="Hz", doc="our HEARTBEAT rate")
    spin_s: float = param(0.0, ge=0.0, le=0.1, unit="s",
                          doc="busy-poll the socket this long before sleeping (0: never spin)")
    signing_key_file: str | None = param(
        None, key="signing.key_file", what="a file path",
        doc="MAVLink 2 signing: a file with the 32-byte secret as 64 hex characters, relative to this file's "
            "folder (give the vehicle the same file: security.signing_key_file); null: no signing")
    signing_link_id: int = param(0, ge=0, le=255, key="signing.link_id", doc="the link id in our signatures")
    require_signing: bool = param(True, key="signing.require",
                                  doc="with a key: refuse unsigned / badly signed / replayed frames")
    signing_key: bytes | None = internal(None, repr=False)  # read from signing_key_file by the loader


@dataclass(frozen=True)
class ThrustMap:
    """Newtons <-> normalised thrust u: F = scale_n * c(u) with c(u) = (1 - k) u + k u^2 (k = ``curve_factor``).
    ``max_thrust``: scale_n = max_thrust_n; ``hover``: scale_n = m g / c(hover_thrust), so that u = hover_thrust
    gives F = m g. ``estimate_hover``: the hover-thrust estimator corrects scale_n in flight."""

    kind: str = param(choices=("max_thrust", "hover"),
                      doc="max_thrust: scale = max_thrust_n; hover: scale = m g / c(hover_thrust)")
    max_thrust_n: float = param(40.0, **POS, unit="N", doc="(kind max_thrust) F = u * max_thrust_n")
    hover_thrust: float = param(0.5, gt=0.0, lt=1.0,
                                doc="(kind hover) normalised thrust that holds hover (PX4 MPC_THR_HOVER)")
    curve_factor: float = param(0.0, ge=0.0, le=1.0, doc="k above (PX4 THR_MDL_FAC); 0: linear")
    estimate_hover: bool = param(False, doc="correct the scale in flight from the vertical acceleration "
                                            "(hover_estimator)")

    def scale_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        if self.kind == "max_thrust":
            return self.max_thrust_n
        return mass_kg * gravity_m_s2 / thrust_curve(self.hover_thrust, self.curve_factor)

    def scale_per_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        """1 / scale_n: the linear map's slope (exact when curve_factor is 0)."""
        return 1.0 / self.scale_n(mass_kg, gravity_m_s2)


@dataclass(frozen=True)
class HoverEstimatorSettings:
    window_s: float = param(0.1, ge=0.01, le=2.0, unit="s",
                            doc="vertical velocity change measured over this much vehicle time")
    initial_sigma_fraction: float = param(0.3, gt=0.0, le=1.0,
                                          doc="1-sigma prior, as a fraction of the configured scale")
    process_noise_fraction_per_sqrt_s: float = param(0.01, ge=0.0, le=1.0, unit="1/sqrt(s)",
                                                     doc="random walk of the scale (battery sag)")
    accel_noise_m_s2: float = param(0.5, gt=0.0, le=100.0, unit="m/s^2",
                                    doc="unmodelled vertical acceleration (drag, gusts), 1 sigma")
    gate_chi2: float = param(10.8, ge=1.0, doc="windows whose innovation exceeds this (1 dof, p ~ 1e-3) are rejected")
    motor_tau_s: float = param(0.0, ge=0.0, le=1.0, unit="s",
                               doc="the motors' first-order lag behind the command; the thrust flown is c(u) s "
                                   "filtered with it (0: none)")
    drag_n_per_m_s: float = param(0.0, ge=0.0, le=100.0, unit="N s/m",
                                  doc="the vehicle's linear drag D = -k v: its vertical impulse is added back "
                                      "before the scale is inferred (0: none)")


@dataclass(frozen=True)
class AutopilotSettings:
    profile: str = param("auto", choices=("auto", "px4", "ardupilot"),
                         doc="detected from the HEARTBEAT (auto); a configured one must match")
    ardupilot_guided_mode: str = param("GUIDED", choices=("GUIDED", "GUIDED_NOGPS"), key="ardupilot.guided_mode",
                                       doc="the mode our attitude targets are flown in")
    ardupilot_hold_mode: str = param("LOITER", choices=("LOITER", "BRAKE"), key="ardupilot.hold_mode",
                                     doc="the hold of the end action and of every safe stop")
    ardupilot_require_thrust_option: bool = param(
        True, key="ardupilot.require_thrust_option",
        doc="read GUID_OPTIONS at start-up; refuse to fly unless bit 3 (8) is set")
    ardupilot_max_guid_timeout_s: float = param(
        0.5, ge=0.1, le=5.0, unit="s", key="ardupilot.max_guid_timeout_s",
        doc="GUID_TIMEOUT is read at start-up: GUIDED flies our last body rates that long when setpoints stop; "
            "longer (or not answered) is set to set_guid_timeout_s, or refused (exit 5)")
    ardupilot_set_guid_timeout_s: float = param(
        0.3, ge=0.0, le=5.0, unit="s", key="ardupilot.set_guid_timeout_s",
        doc="what a too long GUID_TIMEOUT is set to (PARAM_SET, confirmed by PARAM_VALUE; ArduPilot stores it); "
            "0: never set it, refuse instead")
    ardupilot_abort_brake_s: float = param(
        3.0, ge=0.0, le=30.0, unit="s", key="ardupilot.abort_brake_s",
        doc="every hand-over from GUIDED (end action hold, stop, abort): BRAKE first, then the hold mode once "
            "the vehicle is at rest (in-plane speed < 0.3 m/s) or after this long (0: the hold mode at once)")


@dataclass(frozen=True)
class LatencyCompensationSettings:
    enabled: bool = param(True, doc="act on the state the setpoint will meet (Smith predictor); the round trip D "
                                    "is measured with TIMESYNC in vehicle time (0 in lockstep)")
    max_delay_s: float = param(0.1, ge=0.0, le=1.0, unit="s",
                               doc="D is capped here; the state is predicted D ahead with the inputs in flight")
    timesync_rate_hz: float = param(5.0, ge=0.1, le=100.0, unit="Hz", doc="TIMESYNC requests sent beside setpoints")
    window: int = param(9, ge=1, le=1000, doc="D is the median of this many recent round trips")
    autopilot_delay_s: float = param(0.0, ge=0.0, le=0.5, unit="s",
                                     doc="the autopilot's own dead time from setpoint to moment, added to the "
                                         "measured round trip (0: none, the bundled vehicle)")


@dataclass(frozen=True)
class PlaneSettings:
    heading_rad: float = param(0.0, ge=-math.pi, le=math.pi, unit="rad",
                               doc="the plane's +x axis is (cos h, sin h) in (north, east)")
    offset_m: float = param(0.0, ge=-1e4, le=1e4, unit="m", doc="the plane's offset along (-sin h, cos h)")


declare(
    OutOfPlaneGains,
    lateral_kp_per_s2=Param(6.25, ge=0.0, le=100.0, unit="1/s^2",
                                        doc="roll_des = -(kp * lateral + kd * lateral_rate) / g, clipped to "
                                            "max_roll_rad"),
    lateral_kd_per_s=Param(5.0, ge=0.0, le=100.0, unit="1/s", doc="kd above"),
    max_roll_rad=Param(0.3, gt=0.0, le=1.0, unit="rad", doc="the roll wanted is clipped to this"),
    roll_gain_per_s=Param(8.0, gt=0.0, le=100.0, unit="1/s", doc="roll rate = gain * (roll_des - roll)"),
    yaw_gain_per_s=Param(3.0, gt=0.0, le=100.0, unit="1/s", doc="yaw rate = -gain * (yaw - heading)"),
    max_rate_rad_s=Param(3.0, gt=0.0, le=30.0, unit="rad/s",
                                     doc="roll and yaw rate setpoints clipped to this"),
    max_tilt_compensation=Param(1.2, ge=1.0, le=2.0,
                                            doc="thrust scaled by 1 / sqrt(1 - t_lateral^2), at most this"),
    lateral_ki_per_s3=Param(0.0, ge=0.0, le=100.0, unit="1/s^3",
                            doc="integral action: + ki * integral(lateral dt) inside roll_des; 0 = PD only; "
                                "needs kd * kp > ki"),
    max_integral_roll_rad=Param(0.0, ge=0.0, le=0.5, unit="rad",
                                doc="the integral term's share of roll_des is kept within this (anti-windup)"),
    lateral_rate_source=Param("reported", choices=("reported", "positions"),
                              doc="lateral_rate: the vehicle's reported velocity | a filtered difference of its "
                                  "positions"),
    lateral_rate_filter_tau_s=Param(0.1, ge=0.0, le=2.0, unit="s",
                                    doc="(positions) low-pass of the position difference"),
    gravity_m_s2=INTERNAL,  # the controller model's, set by the runtime
)


@dataclass(frozen=True)
class OutOfPlaneSettings:
    """``out_of_plane``: on or off, and the hold's gains (their gravity is the controller model's, set by the
    runtime)."""

    enabled: bool = param(True, doc="roll, yaw and lateral hold for a 3D vehicle (zero on a planar one)")
    gains: OutOfPlaneGains = section(OutOfPlaneGains, key="")


@dataclass(frozen=True)
class EstimatorSettings:
    position_sigma_m: float = param(gt=0.0, le=10.0, unit="m", doc="position measurement noise, 1 sigma")
    velocity_sigma_m_s: float = param(gt=0.0, le=10.0, unit="m/s", doc="velocity measurement noise, 1 sigma")
    angle_sigma_rad: float = param(gt=0.0, le=1.0, unit="rad", doc="pitch measurement noise, 1 sigma")
    angle_rate_sigma_rad_s: float = param(gt=0.0, le=10.0, unit="rad/s", doc="pitch rate measurement noise, 1 sigma")
    accel_noise_m_s2: float = param(gt=0.0, le=100.0, unit="m/s^2/sqrt(Hz)",
                                    doc="sqrt spectral density of unmodelled acceleration")
    angular_accel_noise_rad_s2: float = param(gt=0.0, le=1000.0, unit="rad/s^2/sqrt(Hz)",
                                              doc="sqrt spectral density of unmodelled angular acceleration")
    gate_chi2_position: float = param(ge=1.0, doc="Mahalanobis gate, 4 dof (p ~ 1e-4)")
    gate_chi2_attitude: float = param(ge=1.0, doc="Mahalanobis gate, 2 dof (p ~ 1e-4)")
    held_before_mission: bool = param(True, doc="the vehicle's state is constant until OFFBOARD (bundled vehicle; "
                                                "a grounded real vehicle); false: predict kinematically before mission start")
    max_position_lag_s: float = param(0.0, ge=0.0, le=0.1, unit="s",
                                      doc="position samples up to this much older than the filter's time are shifted "
                                          "with the model and fused (0: dropped)")
    accuracy_margin_sigma: float = param(0.0, ge=0.0, le=5.0,
                                         doc="every barrier widened by this many sigma of the autopilot's own position "
                                             "accuracy (PX4 ESTIMATOR_STATUS; ArduPilot: EKF_STATUS_REPORT's "
                                             "innovation test ratios in metres, margin.py); 0 = off")


@dataclass(frozen=True)
class TrackerSettings:
    position_sigma_m: float = param(gt=0.0, le=10.0, unit="m", doc="obstacle position measurement noise, 1 sigma")
    velocity_sigma_m_s: float = param(gt=0.0, le=10.0, unit="m/s", doc="obstacle velocity measurement noise, 1 sigma")
    jerk_noise_m_s3: float = param(gt=0.0, le=1000.0, unit="m/s^3/sqrt(Hz)",
                                   doc="sqrt spectral density of the obstacle's jerk")
    stale_after_s: float = param(gt=0.0, le=10.0, unit="s", doc="vehicle time without a sample: the track is stale "
                                                                "(an error)")
    gate_chi2: float = param(ge=1.0, doc="Mahalanobis gate of an obstacle sample")
    reacquire_after_gated: int = param(ge=1, le=1000, doc="this many gated samples in a row: re-initialise the "
                                                          "track from the latest")


@dataclass(frozen=True)
class SessionSettings:
    heartbeat_timeout_s: float = param(gt=0.0, le=600.0, unit="s",
                                       doc="wait this long (wall) for the vehicle's first heartbeat")
    command_timeout_s: float = param(gt=0.0, le=60.0, unit="s",
                                     doc="per attempt: ACK and the HEARTBEAT confirming the change")
    command_attempts: int = param(ge=1, le=10, doc="attempts per command")
    telemetry_timeout_s: float = param(gt=0.0, le=600.0, unit="s", doc="wall time to receive the streams at start-up")
    rate_check_s: float = param(gt=0.0, le=60.0, unit="s",
                                doc="vehicle time over which the received rates are measured")
    min_rate_fraction: float = param(gt=0.0, le=1.0, doc="of the requested rate")
    stream_before_offboard_s: float = param(ge=1.0, le=60.0, unit="s",
                                            doc="vehicle time of setpoint streaming before asking for OFFBOARD")
    end_action: str = param(choices=("hold", "land", "hover", "park"),
                            doc="hover: keep flying the CBF controller at the reference's final point for hover_s, "
                                "then hold. park: fly (CBF on) for hover_s to the point farthest from every "
                                "obstacle and every position a moving obstacle was seen at, then hold there (the "
                                "autopilot's hold knows no obstacle)")
    land_timeout_s: float = param(gt=0.0, le=600.0, unit="s", doc="give up waiting for the landing after this")
    hover_s: float = param(10.0, gt=0.0, le=3600.0, unit="s", doc="vehicle time of the hover or park end action")
    retry_rejected_s: float = param(5.0, ge=0.0, le=600.0, unit="s",
                                    doc="a command answered TEMPORARILY_REJECTED is retried with back-off this long")


@dataclass(frozen=True)
class WatchdogSettings:
    telemetry_stale_s: float = param(gt=0.0, le=60.0, unit="s",
                                     doc="wall time without ATTITUDE or LOCAL_POSITION_NED in flight "
                                         "(more than one control period)")
    heartbeat_lost_s: float = param(gt=0.0, le=60.0, unit="s",
                                    doc="wall time without a vehicle heartbeat (1 Hz); 3 s aborted a (c) flight at "
                                        "20 % datagram loss")
    max_consecutive_infeasible: int = param(ge=1, le=100000, doc="infeasible or fallback steps in a row")
    max_consecutive_gated: int = param(ge=1, le=100000,
                                       doc="samples of one kind (position or attitude) rejected in a row by the gate")
    max_position_sigma_m: float = param(gt=0.0, le=100.0, unit="m", doc="estimator divergence bound (1 sigma)")
    max_angle_sigma_rad: float = param(gt=0.0, le=10.0, unit="rad", doc="estimator divergence bound (1 sigma)")
    late_step_fraction: float = param(gt=0.0, le=100.0,
                                      doc="a step is late when its latency exceeds this fraction of the period")
    brake_before_hold_s: float = param(1.5, ge=0.0, le=10.0, unit="s",
                                       doc="on giving up (repeated infeasibility) with a sound estimate: stop "
                                           "where we are with the barrier on, at most this long, then hold; 0: "
                                           "hold at once")


@dataclass(frozen=True)
class RealtimeSettings:
    """Real-time scheduling of the control loop (companion/runtime/realtime.py)."""

    priority: int = 0  # SCHED_FIFO priority 1..99; 0: normal scheduling
    cpu: int | None = None  # pin the loop to this CPU; None: any
    lock_memory: bool = False  # mlockall


@dataclass(frozen=True)
class RealtimeSettings:
    """Real-time scheduling of the control loop (companion/runtime/realtime.py, docs/realtime.md)."""

    priority: int = param(0, ge=0, le=99, doc="SCHED_FIFO priority (--rt-priority); 0: normal scheduling")
    cpu: int | None = param(None, ge=0, le=4095, doc="pin the loop to this CPU (< the machine's CPU count); null: any")
    lock_memory: bool = param(False, doc="mlockall; if the OS refuses any of these, one line says so and the flight "
                                         "goes on")


@dataclass(frozen=True)
class CompanionConfig:
    link: LinkSettings = section(LinkSettings, required=True)
    rate_hz: float = param(ge=10.0, le=2000.0, unit="Hz", key="control.rate_hz",
                           doc="the control rate of companion fly: requested from the vehicle, checked against what it "
                               "streams")
    tau_s: float = param(ge=1e-4, le=1.0, unit="s", key="rate_loop.tau_s",
                         doc="the vehicle's pitch-rate loop time constant (M = J/tau (q_sp - q))")
    thrust_map: ThrustMap = section(ThrustMap, required=True, doc="F = scale * c(u), c(u) = (1 - k) u + k u^2, "
                                                                  "u the normalised thrust sent")
    estimator: EstimatorSettings = section(EstimatorSettings, required=True)
    tracker: TrackerSettings = section(TrackerSettings, key="obstacle_tracker", required=True)
    session: SessionSettings = section(SessionSettings, required=True)
    watchdog: WatchdogSettings = section(WatchdogSettings, required=True)
    autopilot: AutopilotSettings = section(AutopilotSettings)
    plane: PlaneSettings = section(PlaneSettings, doc="where the paper's plane lies in NED")
    out_of_plane: OutOfPlaneSettings = section(OutOfPlaneSettings)
    hover_estimator: HoverEstimatorSettings = section(HoverEstimatorSettings,
                                                      doc="a scalar Kalman filter on the thrust scale")
    latency: LatencyCompensationSettings = section(LatencyCompensationSettings, key="latency_compensation")
    realtime: RealtimeSettings = section(RealtimeSettings, doc="the control loop's scheduling (docs/realtime.md)")
    max_rate_step_rad_s: float | None = param(
        None, gt=0.0, le=100.0, unit="rad/s", key="rate_loop.max_rate_step_rad_s",
        doc="|q_sp - q| is kept within this, and the QP's M_max within the moment of that step (null: no bound)")
    min_thrust_share: float = param(
        0.0, ge=0.0, lt=1.0, key="rate_loop.min_thrust_share",
        doc="rotors make the moment: the position level keeps F_c >= share |T| however far the vehicle is off "
            "theta_c (0: F_c = max(T.q, 0), the paper)")
    source: str = internal("")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


SCHEMA = Schema(CompanionConfig, search=[DEFAULT_COMPANION_CONFIG.parent])


def _read_key(path: Path, key_file: str) -> bytes:
    """The 32-byte secret of link.signing.key_file (64 hexadecimal characters; relative to the file's folder)."""
    kp = Path(key_file)
    if not kp.is_absolute():
        kp = path.parent / kp
    try:
        text = kp.read_text().strip()
    except OSError as exc:
        raise ConfigError(
            path, "link.signing.key_file", key_file, f"cannot read the key file {str(kp)!r}: {exc.strerror or exc}",
            "null, or a path (relative to the configuration file's folder) to a readable key file",
        ) from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(path, "link.signing.key_file", key_file, "the key file must hold 64 hexadecimal characters",
                          "a 32-byte key in hex")
    return key


def load_companion_config(path: str | Path, *, sets: Iterable[str] = ()) -> CompanionConfig:
    """Read and validate a companion configuration (``sets``: ``key.path=value`` overrides). Raises ConfigError."""
    path = Path(path)
    cfg: CompanionConfig = SCHEMA.load(path, sets=sets)
    f = str(path)
    link = cfg.link
    if not link.connect.strip():
        raise ConfigError(f, "link.connect", link.connect, "must not be empty", "a pymavlink connection string")
    if link.signing_key_file is not None:
        if not link.signing_key_file.strip():
            raise ConfigError(f, "link.signing.key_file", link.signing_key_file, "must be a file path or null",
                              "null, or a path to a file holding a 32-byte key in hex")
        link = replace(link, signing_key=_read_key(path, link.signing_key_file))
    wd = cfg.watchdog
    if wd.telemetry_stale_s <= 1.0 / cfg.rate_hz:
        raise ConfigError(
            f, "watchdog.telemetry_stale_s", wd.telemetry_stale_s, "must exceed one control period",
            f"({1.0 / cfg.rate_hz:.6g}, 60]",
        )
    ap = cfg.autopilot
    if ap.ardupilot_set_guid_timeout_s != 0.0 and not 0.1 <= ap.ardupilot_set_guid_timeout_s <= ap.ardupilot_max_guid_timeout_s:
        raise ConfigError(
            f, "autopilot.ardupilot.set_guid_timeout_s", ap.ardupilot_set_guid_timeout_s,
            "must be 0 (never set) or within ArduPilot's 0.1 s and autopilot.ardupilot.max_guid_timeout_s",
            f"0 or [0.1, {ap.ardupilot_max_guid_timeout_s:g}]",
        )
    og = cfg.out_of_plane.gains
    if og.lateral_ki_per_s3 > 0.0 and not og.lateral_ki_per_s3 < og.lateral_kp_per_s2 * og.lateral_kd_per_s:
        # s^3 + kd s^2 + kp s + ki: stable (Routh-Hurwitz) only for kd kp > ki
        raise ConfigError(f, "out_of_plane.lateral_ki_per_s3", og.lateral_ki_per_s3,
                          "the lateral hold with integral action is unstable unless ki < kp * kd",
                          f"[0, {og.lateral_kp_per_s2 * og.lateral_kd_per_s:g})")
    cpu = cfg.realtime.cpu
    if cpu is not None and cpu >= (os.cpu_count() or 1):
        raise ConfigError(f, "realtime.cpu", cpu, f"no such CPU on this machine ({os.cpu_count()} CPUs)",
                          f"[0, {(os.cpu_count() or 1) - 1}] or null")
    return replace(cfg, link=link, source=f)
