"""``config/companion.yaml``: link, estimator, rate loop, thrust map, session and watchdog settings.

Loaded into frozen dataclasses with :class:`companion.config.errors.Section`, so that every error names
the file, the key, the value and the allowed range, and unknown keys are errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion.config.errors import ConfigError, Section, load_yaml_mapping
from companion.control.outofplane import OutOfPlaneGains
from companion.estimation.hover import thrust_curve


@dataclass(frozen=True)
class LinkSettings:
    connect: str
    source_system: int
    source_component: int
    target_system: int
    target_component: int
    heartbeat_rate_hz: float
    spin_s: float
    signing_key: bytes | None
    signing_link_id: int
    require_signing: bool


@dataclass(frozen=True)
class ThrustMap:
    """Newtons ↔ normalised thrust u: F = scale_n · c(u) with c(u) = (1 - k) u + k u² (k = ``curve_factor``).
    ``max_thrust``: scale_n = max_thrust_n; ``hover``: scale_n = m g / c(hover_thrust), so that u = hover_thrust
    gives F = m g. ``estimate_hover``: the hover-thrust estimator corrects scale_n in flight."""

    kind: str
    max_thrust_n: float
    hover_thrust: float
    curve_factor: float = 0.0
    estimate_hover: bool = False

    def scale_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        if self.kind == "max_thrust":
            return self.max_thrust_n
        return mass_kg * gravity_m_s2 / thrust_curve(self.hover_thrust, self.curve_factor)

    def scale_per_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        """1 / scale_n: the linear map's slope (exact when curve_factor is 0)."""
        return 1.0 / self.scale_n(mass_kg, gravity_m_s2)


@dataclass(frozen=True)
class HoverEstimatorSettings:
    window_s: float
    initial_sigma_fraction: float
    process_noise_fraction_per_sqrt_s: float
    accel_noise_m_s2: float
    gate_chi2: float
    motor_tau_s: float = 0.0  # the motors' first-order lag behind the command (0: none)


@dataclass(frozen=True)
class AutopilotSettings:
    profile: str  # auto | px4 | ardupilot
    ardupilot_guided_mode: str  # GUIDED | GUIDED_NOGPS
    ardupilot_hold_mode: str  # LOITER | BRAKE
    ardupilot_require_thrust_option: bool


@dataclass(frozen=True)
class LatencyCompensationSettings:
    enabled: bool
    max_delay_s: float
    timesync_rate_hz: float
    window: int


@dataclass(frozen=True)
class PlaneSettings:
    heading_rad: float
    offset_m: float


@dataclass(frozen=True)
class OutOfPlaneSettings:
    """``out_of_plane``: on or off, and the hold's gains (their gravity is the controller model's, set by the
    runtime)."""

    enabled: bool
    gains: OutOfPlaneGains


@dataclass(frozen=True)
class EstimatorSettings:
    position_sigma_m: float
    velocity_sigma_m_s: float
    angle_sigma_rad: float
    angle_rate_sigma_rad_s: float
    accel_noise_m_s2: float
    angular_accel_noise_rad_s2: float
    gate_chi2_position: float
    gate_chi2_attitude: float
    held_before_mission: bool
    max_position_lag_s: float = 0.0  # position samples this much older than the filter time: shifted and fused
    accuracy_margin_sigma: float = 0.0  # barriers widened by this many sigma of the autopilot's position accuracy


@dataclass(frozen=True)
class TrackerSettings:
    position_sigma_m: float
    velocity_sigma_m_s: float
    jerk_noise_m_s3: float
    stale_after_s: float
    gate_chi2: float
    reacquire_after_gated: int


@dataclass(frozen=True)
class SessionSettings:
    heartbeat_timeout_s: float
    command_timeout_s: float
    command_attempts: int
    telemetry_timeout_s: float
    rate_check_s: float
    min_rate_fraction: float
    stream_before_offboard_s: float
    end_action: str
    land_timeout_s: float
    hover_s: float = 10.0


@dataclass(frozen=True)
class WatchdogSettings:
    telemetry_stale_s: float
    heartbeat_lost_s: float
    max_consecutive_infeasible: int
    max_consecutive_gated: int
    max_position_sigma_m: float
    max_angle_sigma_rad: float
    late_step_fraction: float


@dataclass(frozen=True)
class CompanionConfig:
    link: LinkSettings
    rate_hz: float
    tau_s: float
    thrust_map: ThrustMap
    estimator: EstimatorSettings
    tracker: TrackerSettings
    session: SessionSettings
    watchdog: WatchdogSettings
    autopilot: AutopilotSettings = AutopilotSettings("auto", "GUIDED", "LOITER", True)
    plane: PlaneSettings = PlaneSettings(0.0, 0.0)
    out_of_plane: OutOfPlaneSettings = OutOfPlaneSettings(True, OutOfPlaneGains(6.25, 5.0, 0.3, 8.0, 3.0, 3.0, 1.2))
    hover_estimator: HoverEstimatorSettings = HoverEstimatorSettings(0.1, 0.3, 0.01, 0.5, 10.8)
    latency: LatencyCompensationSettings = LatencyCompensationSettings(True, 0.1, 5.0, 9)
    source: str = ""

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def _signing(path: Path, sec: Section) -> dict:
    """link.signing: {key_file: PATH | null, link_id: 0..255, require: bool}. The key file holds the 32-byte
    secret as 64 hexadecimal characters; a relative path is taken from the configuration file's folder."""
    key_file = sec.raw("key_file", None)
    link_id = int(sec.number("link_id", 0, lo=0, hi=255, integer=True))
    require = sec.boolean("require", True)
    sec.finish()
    key = None
    if key_file is not None:
        if not isinstance(key_file, str) or not key_file.strip():
            raise ConfigError(
                path, "link.signing.key_file", key_file, "must be a file path or null",
                "null, or a path to a file holding a 32-byte key in hex",
            )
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
            raise ConfigError(
                path, "link.signing.key_file", key_file, "the key file must hold 64 hexadecimal characters",
                "a 32-byte key in hex",
            )
    return {"signing_key": key, "signing_link_id": link_id, "require_signing": require}


def _pos(sec: Section, name: str, hi: float | None = None) -> float:
    return sec.number(name, lo=0.0, lo_open=True, hi=hi)


def load_companion_config(path: str | Path) -> CompanionConfig:
    path = Path(path)
    top = Section(path, "", load_yaml_mapping(path))

    s = top.section("link")
    link = LinkSettings(
        connect=s.string("connect"),
        source_system=int(s.number("source_system", lo=1, hi=255, integer=True)),
        source_component=int(s.number("source_component", lo=1, hi=255, integer=True)),
        target_system=int(s.number("target_system", lo=1, hi=255, integer=True)),
        target_component=int(s.number("target_component", lo=1, hi=255, integer=True)),
        heartbeat_rate_hz=s.number("heartbeat_rate_hz", 1.0, lo=0.2, hi=10.0),
        spin_s=s.number("spin_s", 0.0, lo=0.0, hi=0.1),
        **_signing(path, s.section("signing", {})),
    )
    if not link.connect.strip():
        raise ConfigError(path, "link.connect", link.connect, "must not be empty", "a pymavlink connection string")
    s.finish()

    s = top.section("control")
    rate_hz = s.number("rate_hz", lo=10.0, hi=2000.0)
    s.finish()

    s = top.section("rate_loop")
    tau_s = s.number("tau_s", lo=1e-4, hi=1.0)
    s.finish()

    s = top.section("thrust_map")
    tm = ThrustMap(
        kind=s.string("kind", choices=("max_thrust", "hover")),
        max_thrust_n=s.number("max_thrust_n", 40.0, lo=0.0, lo_open=True),
        hover_thrust=s.number("hover_thrust", 0.5, lo=0.0, lo_open=True, hi=1.0, hi_open=True),
        curve_factor=s.number("curve_factor", 0.0, lo=0.0, hi=1.0),
        estimate_hover=s.boolean("estimate_hover", False),
    )
    s.finish()

    s = top.section("hover_estimator", {})
    he = HoverEstimatorSettings(
        window_s=s.number("window_s", 0.1, lo=0.01, hi=2.0),
        initial_sigma_fraction=s.number("initial_sigma_fraction", 0.3, lo=0.0, lo_open=True, hi=1.0),
        process_noise_fraction_per_sqrt_s=s.number("process_noise_fraction_per_sqrt_s", 0.01, lo=0.0, hi=1.0),
        accel_noise_m_s2=s.number("accel_noise_m_s2", 0.5, lo=0.0, lo_open=True, hi=100.0),
        gate_chi2=s.number("gate_chi2", 10.8, lo=1.0),
        motor_tau_s=s.number("motor_tau_s", 0.0, lo=0.0, hi=1.0),
    )
    s.finish()

    s = top.section("autopilot", {})
    ap_profile = s.string("profile", "auto", choices=("auto", "px4", "ardupilot"))
    a = s.section("ardupilot", {})
    ap = AutopilotSettings(
        profile=ap_profile,
        ardupilot_guided_mode=a.string("guided_mode", "GUIDED", choices=("GUIDED", "GUIDED_NOGPS")),
        ardupilot_hold_mode=a.string("hold_mode", "LOITER", choices=("LOITER", "BRAKE")),
        ardupilot_require_thrust_option=a.boolean("require_thrust_option", True),
    )
    a.finish()
    s.finish()

    s = top.section("latency_compensation", {})
    lat = LatencyCompensationSettings(
        enabled=s.boolean("enabled", True),
        max_delay_s=s.number("max_delay_s", 0.1, lo=0.0, hi=1.0),
        timesync_rate_hz=s.number("timesync_rate_hz", 5.0, lo=0.1, hi=100.0),
        window=int(s.number("window", 9, lo=1, hi=1000, integer=True)),
    )
    s.finish()

    s = top.section("plane", {})
    plane = PlaneSettings(
        heading_rad=s.number("heading_rad", 0.0, lo=-3.141592653589793, hi=3.141592653589793),
        offset_m=s.number("offset_m", 0.0, lo=-1e4, hi=1e4),
    )
    s.finish()

    s = top.section("out_of_plane", {})
    oop_enabled = s.boolean("enabled", True)
    oop = OutOfPlaneSettings(oop_enabled, OutOfPlaneGains(
        lateral_kp_per_s2=s.number("lateral_kp_per_s2", 6.25, lo=0.0, hi=100.0),
        lateral_kd_per_s=s.number("lateral_kd_per_s", 5.0, lo=0.0, hi=100.0),
        max_roll_rad=s.number("max_roll_rad", 0.3, lo=0.0, lo_open=True, hi=1.0),
        roll_gain_per_s=s.number("roll_gain_per_s", 8.0, lo=0.0, lo_open=True, hi=100.0),
        yaw_gain_per_s=s.number("yaw_gain_per_s", 3.0, lo=0.0, lo_open=True, hi=100.0),
        max_rate_rad_s=s.number("max_rate_rad_s", 3.0, lo=0.0, lo_open=True, hi=30.0),
        max_tilt_compensation=s.number("max_tilt_compensation", 1.2, lo=1.0, hi=2.0),
    ))
    s.finish()

    s = top.section("estimator")
    est = EstimatorSettings(
        position_sigma_m=_pos(s, "position_sigma_m", 10.0),
        velocity_sigma_m_s=_pos(s, "velocity_sigma_m_s", 10.0),
        angle_sigma_rad=_pos(s, "angle_sigma_rad", 1.0),
        angle_rate_sigma_rad_s=_pos(s, "angle_rate_sigma_rad_s", 10.0),
        accel_noise_m_s2=_pos(s, "accel_noise_m_s2", 100.0),
        angular_accel_noise_rad_s2=_pos(s, "angular_accel_noise_rad_s2", 1000.0),
        gate_chi2_position=s.number("gate_chi2_position", lo=1.0),
        gate_chi2_attitude=s.number("gate_chi2_attitude", lo=1.0),
        held_before_mission=s.boolean("held_before_mission", True),
        max_position_lag_s=s.number("max_position_lag_s", 0.0, lo=0.0, hi=0.1),
        accuracy_margin_sigma=s.number("accuracy_margin_sigma", 0.0, lo=0.0, hi=5.0),
    )
    s.finish()

    s = top.section("obstacle_tracker")
    tr = TrackerSettings(
        position_sigma_m=_pos(s, "position_sigma_m", 10.0),
        velocity_sigma_m_s=_pos(s, "velocity_sigma_m_s", 10.0),
        jerk_noise_m_s3=_pos(s, "jerk_noise_m_s3", 1000.0),
        stale_after_s=_pos(s, "stale_after_s", 10.0),
        gate_chi2=s.number("gate_chi2", lo=1.0),
        reacquire_after_gated=int(s.number("reacquire_after_gated", lo=1, hi=1000, integer=True)),
    )
    s.finish()

    s = top.section("session")
    ss = SessionSettings(
        heartbeat_timeout_s=_pos(s, "heartbeat_timeout_s", 600.0),
        command_timeout_s=_pos(s, "command_timeout_s", 60.0),
        command_attempts=int(s.number("command_attempts", lo=1, hi=10, integer=True)),
        telemetry_timeout_s=_pos(s, "telemetry_timeout_s", 600.0),
        rate_check_s=_pos(s, "rate_check_s", 60.0),
        min_rate_fraction=s.number("min_rate_fraction", lo=0.0, lo_open=True, hi=1.0),
        stream_before_offboard_s=s.number("stream_before_offboard_s", lo=1.0, hi=60.0),
        end_action=s.string("end_action", choices=("hold", "land", "hover", "park")),
        land_timeout_s=_pos(s, "land_timeout_s", 600.0),
        hover_s=s.number("hover_s", 10.0, lo=0.0, lo_open=True, hi=3600.0),
    )
    s.finish()

    s = top.section("watchdog")
    wd = WatchdogSettings(
        telemetry_stale_s=_pos(s, "telemetry_stale_s", 60.0),
        heartbeat_lost_s=_pos(s, "heartbeat_lost_s", 60.0),
        max_consecutive_infeasible=int(s.number("max_consecutive_infeasible", lo=1, hi=100000, integer=True)),
        max_consecutive_gated=int(s.number("max_consecutive_gated", lo=1, hi=100000, integer=True)),
        max_position_sigma_m=_pos(s, "max_position_sigma_m", 100.0),
        max_angle_sigma_rad=_pos(s, "max_angle_sigma_rad", 10.0),
        late_step_fraction=s.number("late_step_fraction", lo=0.0, lo_open=True, hi=100.0),
    )
    s.finish()
    top.finish()
    if wd.telemetry_stale_s <= 1.0 / rate_hz:
        raise ConfigError(
            path, "watchdog.telemetry_stale_s", wd.telemetry_stale_s, "must exceed one control period",
            f"({1.0 / rate_hz:.6g}, 60]",
        )
    return CompanionConfig(
        link=link, rate_hz=rate_hz, tau_s=tau_s, thrust_map=tm, estimator=est, tracker=tr, session=ss,
        watchdog=wd, autopilot=ap, plane=plane, out_of_plane=oop, hover_estimator=he, latency=lat,
        source=str(path),
    )
