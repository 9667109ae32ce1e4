"""``config/companion.yaml``: link, estimator, rate loop, thrust map, session and watchdog settings.

Loaded into frozen dataclasses with :class:`companion.config.errors.Section`, so that every error names
the file, the key, the value and the allowed range, and unknown keys are errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from companion.config.errors import ConfigError, Section, load_yaml_mapping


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
    """Newtons → normalised thrust. ``max_thrust``: F / max_thrust_n; ``hover``: hover_thrust · F / (m g)."""

    kind: str
    max_thrust_n: float
    hover_thrust: float

    def scale_per_n(self, mass_kg: float, gravity_m_s2: float) -> float:
        if self.kind == "max_thrust":
            return 1.0 / self.max_thrust_n
        return self.hover_thrust / (mass_kg * gravity_m_s2)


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
    )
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
        end_action=s.string("end_action", choices=("hold", "land")),
        land_timeout_s=_pos(s, "land_timeout_s", 600.0),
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
        watchdog=wd, source=str(path),
    )
