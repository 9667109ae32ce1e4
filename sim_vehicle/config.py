"""``config/vehicle.yaml`` (the airframe, sensors, autopilot and time) and the scenario's world.

Every parameter of ``config/vehicle.yaml`` is declared once below (default, bounds, unit, description:
:mod:`sim_vehicle.declare`); every key is optional. An override file (``base: vehicle.yaml``) or
``--set key.path=value`` changes only the keys given.

The scenario files are the companion's format (documented at the top of ``companion/config/scenario.py``);
this is sim_vehicle's own reader of the parts the vehicle needs: ``initial_state``, ``obstacles`` (with
``motion`` for moving ones), ``world.ground_y_m`` and ``duration_s``. ``reference`` and ``barrier`` are the
companion's and are only accepted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable

from sim_vehicle.declare import Schema, internal, param, section
from sim_vehicle.resources import config_path
from sim_vehicle.errors import Section, VehicleConfigError, load_yaml_mapping

INF = math.inf
DYNAMICS = ("planar", "3d")
PROFILES = ("px4", "ardupilot")
GUID_OPTIONS_MAX = 2**24  # an INT32 parameter sent as a float: exact integers up to 2^24
POS = dict(gt=0.0)  # (0, inf)
TAU = dict(gt=0.0, le=1.0)  # (0, 1]
# ground.impact_speed_m_s must be at least this multiple of autopilot.land_speed_m_s: LAND touches down at
# the land speed (a little faster when it brakes from a faster descent), and a landing is not a collision.
IMPACT_OVER_LAND_SPEED_MIN = 1.5


@dataclass(frozen=True)
class AirframeConfig:
    """The nominal airframe (the paper's values), as the autopilot is tuned for it."""

    mass_kg: float = param(1.0, **POS, unit="kg", doc="nominal mass")
    inertia_kg_m2: float = param(0.25, **POS, unit="kg m^2", doc="nominal pitch inertia (body y)")
    thrust_max_n: float = param(40.0, **POS, unit="N", doc="F = thrust * thrust_max_n * mismatch.thrust_scale")
    moment_max_nm: float = param(20.0, **POS, unit="N m", doc="the rate loop's moment clip")
    gravity_m_s2: float = param(9.81, **POS, unit="m/s^2", doc="gravity")
    rate_loop_tau_s: float = param(0.02, **TAU, unit="s", doc="M = clip((J/tau)(q_sp - q), +-moment_max_nm), J nominal")


@dataclass(frozen=True)
class MismatchConfig:
    """The true plant relative to the nominal airframe (1 = no mismatch)."""

    mass_scale: float = param(1.0, ge=0.1, le=10.0, doc="true mass / nominal")
    inertia_scale: float = param(1.0, ge=0.1, le=10.0, doc="true inertia / nominal")
    thrust_scale: float = param(1.0, ge=0.1, le=10.0, doc="true thrust / nominal")


@dataclass(frozen=True)
class WindConfig:
    force_n: tuple[float, float] = param((0.0, 0.0), unit="N", doc="constant force in the paper's plane (x north, y up)")
    gust_std_n: float = param(0.0, ge=0.0, unit="N", doc="stationary std of an Ornstein-Uhlenbeck gust force per axis")
    gust_tau_s: float = param(1.0, **POS, unit="s", doc="gust correlation time")


@dataclass(frozen=True)
class TimingConfig:
    control_rate_hz: float = param(250.0, gt=0.0, le=1000.0, unit="Hz", doc="one telemetry period; the lockstep step")
    physics_rate_hz: float = param(1000.0, gt=0.0, le=100000.0, unit="Hz",
                                   doc="RK4 grid; an integer multiple of control_rate_hz")
    lockstep_timeout_s: float = param(0.2, gt=0.0, le=10.0, unit="s",
                                      doc="wall-clock wait for the answering setpoint in lockstep")
    lockstep_spin_s: float = param(0.001, ge=0.0, le=0.01, unit="s",
                                   doc="busy-poll this long before blocking (a blocked wake-up costs ~80 us)")

    @property
    def substeps(self) -> int:
        return int(round(self.physics_rate_hz / self.control_rate_hz))


@dataclass(frozen=True)
class SensorConfig:
    position_rate_hz: float = param(250.0, gt=0.0, le=1000.0, unit="Hz",
                                    doc="LOCAL_POSITION_NED; timing.control_rate_hz / rate must be an integer "
                                        "(absent: the control rate)")
    attitude_rate_hz: float = param(250.0, gt=0.0, le=1000.0, unit="Hz",
                                    doc="ATTITUDE and ATTITUDE_QUATERNION; same rule")
    position_noise_m: float = param(0.01, ge=0.0, unit="m", key="noise.position_m", doc="1 sigma, Gaussian, seeded")
    velocity_noise_m_s: float = param(0.02, ge=0.0, unit="m/s", key="noise.velocity_m_s", doc="1 sigma")
    angle_noise_rad: float = param(0.005, ge=0.0, unit="rad", key="noise.angle_rad", doc="1 sigma")
    angular_rate_noise_rad_s: float = param(0.02, ge=0.0, unit="rad/s", key="noise.angular_rate_rad_s", doc="1 sigma")
    position_bias_m: tuple[float, float] = param((0.0, 0.0), unit="m", key="bias.position_m",
                                                 doc="constant, in the paper's frame")
    velocity_bias_m_s: tuple[float, float] = param((0.0, 0.0), unit="m/s", key="bias.velocity_m_s", doc="constant")
    angle_bias_rad: float = param(0.0, unit="rad", key="bias.angle_rad", doc="constant")
    angular_rate_bias_rad_s: float = param(0.0, unit="rad/s", key="bias.angular_rate_rad_s", doc="constant")


@dataclass(frozen=True)
class AutopilotConfig:
    offboard_loss_timeout_s: float = param(0.5, gt=0.0, le=60.0, unit="s", doc="PX4 COM_OF_LOSS_T (vehicle time)")
    failsafe_hold_s: float = param(3.0, ge=0.0, le=600.0, unit="s",
                                   doc="after offboard loss: hold this long, then land")
    max_body_rate_rad_s: float = param(30.0, **POS, unit="rad/s", doc="larger setpoint rates are refused and counted")
    land_speed_m_s: float = param(1.0, gt=0.0, le=10.0, unit="m/s", doc="AUTO.LAND descent rate")
    disarm_after_land_s: float = param(2.0, ge=0.0, le=60.0, unit="s",
                                       doc="auto-disarm this long after touchdown (PX4 COM_DISARM_LAND)")
    hold_kp_per_s2: float = param(4.0, **POS, unit="1/s^2", doc="hold/land position gain (acceleration per metre)")
    hold_kd_per_s: float = param(4.0, **POS, unit="1/s", doc="hold/land velocity gain")
    attitude_gain_per_s: float = param(10.0, **POS, unit="1/s", doc="hold/land attitude loop (rate per radian)")
    max_tilt_rad: float = param(0.6, gt=0.0, le=1.5, unit="rad", doc="hold/land tilt limit")
    profile: str = param("px4", choices=PROFILES, doc="the autopilot the vehicle presents itself as")
    ardupilot_guid_options: int = param(8, ge=0, le=GUID_OPTIONS_MAX,
                                        doc="GUID_OPTIONS (bit 3 = 8: SET_ATTITUDE_TARGET thrust is thrust, else a "
                                            "climb rate); settable over PARAM_SET")
    ardupilot_guid_timeout_s: float = param(3.0, gt=0.0, le=60.0, unit="s",
                                            doc="GUID_TIMEOUT: GUIDED levels after this long without a setpoint")


@dataclass(frozen=True)
class PlaneConfig:
    """Where the scenario's plane lies in NED: +x along u = (cos h, sin h) (north, east), offset along
    e = (−sin h, cos h) (planar dynamics ignore the offset)."""

    heading_rad: float = param(0.0, ge=-math.pi, le=math.pi, unit="rad",
                               doc="the plane's +x is u = (cos h, sin h) in (north, east)")
    offset_m: float = param(0.0, unit="m", doc="the plane's offset along e = (-sin h, cos h) (right of u)")


@dataclass(frozen=True)
class GustStepConfig:
    """A lateral step force along +e during [start_s, start_s + duration_s) of mission time."""

    force_n: float = param(0.0, unit="N", doc="the step's force along +e")
    start_s: float = param(2.0, ge=0.0, unit="s", doc="mission time of the step")
    duration_s: float = param(1.0, ge=0.0, unit="s", doc="how long it lasts")


@dataclass(frozen=True)
class Dynamics3DConfig:
    roll_inertia_kg_m2: float = param(0.25, **POS, unit="kg m^2", doc="body x (pitch: vehicle.inertia_kg_m2, body y)")
    yaw_inertia_kg_m2: float = param(0.45, **POS, unit="kg m^2", doc="body z")
    roll_rate_tau_s: float = param(0.02, **TAU, unit="s", doc="roll rate loop (pitch: vehicle.rate_loop_tau_s)")
    yaw_rate_tau_s: float = param(0.05, **TAU, unit="s", doc="yaw rate loop")
    roll_moment_max_nm: float = param(20.0, **POS, unit="N m", doc="roll moment clip")
    yaw_moment_max_nm: float = param(5.0, **POS, unit="N m", doc="yaw moment clip")
    thrust_curve_factor: float = param(0.3, ge=0.0, le=1.0,
                                       doc="F = thrust_max_n * thrust_scale * ((1-k) u + k u^2) (planar: linear)")
    lateral_wind_n: float = param(0.0, unit="N", doc="constant force along +e")
    gust: GustStepConfig = section(GustStepConfig, doc="lateral step gust along +e")
    initial_roll_rad: float = param(0.0, ge=-1.5, le=1.5, unit="rad",
                                    doc="initial errors at mission start (held before it too)")
    initial_yaw_error_rad: float = param(0.0, ge=-math.pi, le=math.pi, unit="rad", doc="yaw - heading_rad")
    initial_lateral_m: float = param(0.0, unit="m", doc="offset from the plane along e")


@dataclass(frozen=True)
class SecurityConfig:
    """MAVLink 2 signing (``security``). No key: nothing is signed and nothing is checked."""

    key_file: str | None = param(None, key="signing_key_file", what="a file path",
                                 doc="file with the 32-byte secret as 64 hex characters (whitespace around it is "
                                     "ignored; the companion's link.signing.key_file format), relative to this "
                                     "file's folder; null: sign nothing, check nothing")
    require_signing_setting: bool | None = param(
        None, key="require_signing",
        doc="null = true when a key file is given: refuse and count unsigned frames; badly signed and replayed "
            "ones are refused either way")
    link_id: int = param(0, ge=0, le=255, doc="the link id in the vehicle's signatures")
    signing_key: bytes | None = internal(None, repr=False)  # read from key_file by the loader
    require_signing: bool = internal(False)  # require_signing_setting resolved

    @property
    def enabled(self) -> bool:
        return self.signing_key is not None


@dataclass(frozen=True)
class VehicleConfig:
    airframe: AirframeConfig = section(AirframeConfig, key="vehicle")
    mismatch: MismatchConfig = section(MismatchConfig)
    actuator_delay_s: float = param(0.0, ge=0.0, le=1.0, unit="s", key="actuator.delay_s",
                                    doc="setpoints take effect this long after the period they answer")
    wind: WindConfig = section(WindConfig)
    ground_impact_speed_m_s: float = param(2.0, **POS, unit="m/s", key="ground.impact_speed_m_s",
                                           doc="touching the ground faster than this counts as a collision; at "
                                               "least 1.5 x autopilot.land_speed_m_s (a LAND touchdown is not one)")
    timing: TimingConfig = section(TimingConfig)
    sensors: SensorConfig = section(SensorConfig)
    autopilot: AutopilotConfig = section(AutopilotConfig)
    security: SecurityConfig = section(SecurityConfig, doc="MAVLink 2 message signing; off without a key file")
    dynamics: str = param("planar", choices=DYNAMICS, key="vehicle.dynamics",
                          doc="3d: a 6-DOF rigid body (dynamics_3d, config/vehicle_3d.yaml)")
    plane: PlaneConfig = section(PlaneConfig, doc="where the scenario's plane lies in NED (planar ignores offset_m)")
    dynamics_3d: Dynamics3DConfig = section(Dynamics3DConfig, doc="read in 3d only")
    source: str = internal("<defaults>", compare=False)


DEFAULT_VEHICLE_CONFIG = config_path("vehicle.yaml")
SCHEMA = Schema(VehicleConfig, search=[DEFAULT_VEHICLE_CONFIG.parent])


def load_vehicle_config(path: str | Path | None, *, sets: Iterable[str] = ()) -> VehicleConfig:
    """Read ``config/vehicle.yaml`` (None: the defaults) with ``sets`` (``key.path=value``) applied.
    Raises VehicleConfigError."""
    from sim_vehicle.declare import Document

    if path is None and not sets:
        return VehicleConfig()
    doc = Document.read(path, SCHEMA.search) if path is not None else Document.empty("<defaults>")
    for s in sets:
        doc.apply_set(s)
    f = doc.file
    # the sensor streams default to the control rate (whatever it is set to)
    timing = doc.data.get("timing")
    control = timing.get("control_rate_hz") if isinstance(timing, dict) else None
    sensors = doc.data.get("sensors")
    if control is not None and (sensors is None or isinstance(sensors, dict)):
        for name in ("position_rate_hz", "attitude_rate_hz"):
            if sensors is None or name not in sensors:
                sensors = dict(sensors or {}, **{name: control})
        doc.data["sensors"] = sensors
    cfg: VehicleConfig = SCHEMA.validate(doc)

    t = cfg.timing
    ratio = t.physics_rate_hz / t.control_rate_hz
    if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
        raise VehicleConfigError(
            f, "timing.physics_rate_hz", t.physics_rate_hz,
            f"must be an integer multiple of timing.control_rate_hz = {t.control_rate_hz:g}",
            f"{t.control_rate_hz:g} * n, n = 1, 2, ...",
        )
    for name in ("position_rate_hz", "attitude_rate_hz"):
        rate = getattr(cfg.sensors, name)
        if rate > t.control_rate_hz:
            raise VehicleConfigError(f, f"sensors.{name}", rate, "out of range", f"(0.0, {t.control_rate_hz}]")
        k = t.control_rate_hz / rate
        if abs(k - round(k)) > 1e-9:
            raise VehicleConfigError(
                f, f"sensors.{name}", rate, f"timing.control_rate_hz / rate must be an integer (control rate "
                f"{t.control_rate_hz:g} Hz)", f"{t.control_rate_hz:g} / n, n = 1, 2, ...",
            )
    impact, land = cfg.ground_impact_speed_m_s, cfg.autopilot.land_speed_m_s
    if impact < IMPACT_OVER_LAND_SPEED_MIN * land:
        raise VehicleConfigError(
            f, "ground.impact_speed_m_s", impact,
            f"must exceed autopilot.land_speed_m_s = {land:g} by a margin (a LAND touchdown would count as a "
            f"collision)",
            f"[{IMPACT_OVER_LAND_SPEED_MIN:g} * autopilot.land_speed_m_s, inf) = "
            f"[{IMPACT_OVER_LAND_SPEED_MIN * land:g}, inf)",
        )
    return replace(cfg, security=_security(f, cfg.security), source=f)


def with_overrides(cfg: VehicleConfig, *, dynamics: str | None = None, profile: str | None = None) -> VehicleConfig:
    """The configuration with the CLI's ``--dynamics`` / ``--autopilot`` applied (None: keep the file's)."""
    from dataclasses import replace

    if dynamics is not None:
        cfg = replace(cfg, dynamics=dynamics)
    if profile is not None:
        cfg = replace(cfg, autopilot=replace(cfg.autopilot, profile=profile))
    return cfg


def read_signing_key(key_file: str | Path, *, config_file: str | Path, key: str) -> bytes:
    """The 32-byte secret from a key file of 64 hexadecimal characters (surrounding whitespace ignored).

    A relative path is taken from ``config_file``'s folder. Errors name the config file, ``key``, the path
    as written and what is allowed.
    """
    kp = Path(key_file)
    if not kp.is_absolute():
        kp = Path(config_file).parent / kp
    try:
        text = kp.read_text(encoding="ascii", errors="replace").strip()
    except OSError as exc:
        raise VehicleConfigError(config_file, key, str(key_file),
                                 f"cannot read the key file {str(kp)!r}: {exc.strerror or exc}",
                                 "a readable file with 64 hexadecimal characters") from None
    if len(text) != 64:
        raise VehicleConfigError(config_file, key, str(key_file),
                                 f"the key file holds {len(text)} characters, not 64",
                                 "64 hexadecimal characters (a 32-byte key)")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise VehicleConfigError(config_file, key, str(key_file), "the key file is not hexadecimal",
                                 "64 hexadecimal characters (a 32-byte key)") from None


def _security(f: str, sec: SecurityConfig) -> SecurityConfig:
    """security: the key read from signing_key_file; require_signing resolved (null: true with a key)."""
    require_raw = sec.require_signing_setting
    if sec.key_file is None:
        if require_raw:
            raise VehicleConfigError(f, "security.require_signing", require_raw,
                                     "signing cannot be required without security.signing_key_file",
                                     "false without a key file")
        return replace(sec, require_signing=False)
    if not sec.key_file.strip():
        raise VehicleConfigError(f, "security.signing_key_file", sec.key_file, "must be a file path or null",
                                 "a path (relative to this file's folder) or null")
    key = read_signing_key(sec.key_file, config_file=f, key="security.signing_key_file")
    return replace(sec, signing_key=key, require_signing=True if require_raw is None else require_raw)


# ---------------------------------------------------------------------------------------------- scenario


@dataclass(frozen=True)
class Harmonic:
    """p(t) = offset_m + amplitude_m cos(omega_rad_s t + phase_rad), with its analytic derivatives."""

    offset_m: float = 0.0
    amplitude_m: float = 0.0
    omega_rad_s: float = 0.0
    phase_rad: float = 0.0

    def position(self, t_s: float) -> float:
        return self.offset_m + self.amplitude_m * math.cos(self.omega_rad_s * t_s + self.phase_rad)

    def velocity(self, t_s: float) -> float:
        return -self.amplitude_m * self.omega_rad_s * math.sin(self.omega_rad_s * t_s + self.phase_rad)


@dataclass(frozen=True)
class WorldObstacle:
    id: str
    kind: str  # "static" | "moving"
    radius_m: float
    center_m: tuple[float, float] | None = None
    mavlink_sysid: int | None = None
    motion_x: Harmonic | None = None
    motion_y: Harmonic | None = None


@dataclass(frozen=True)
class ScenarioWorld:
    name: str
    duration_s: float
    initial_state: tuple[float, float, float, float, float, float]  # x, y, theta, vx, vy, theta_rate
    obstacles: tuple[WorldObstacle, ...]
    ground_y_m: float | None
    source: str = field(default="", compare=False)


_SCENARIO_KEYS_OF_THE_COMPANION = ("reference", "barrier", "description")
_AXIS_KEYS = ("offset_m", "amplitude_m", "omega_rad_s", "phase_rad")


def _harmonic(sec: Section) -> Harmonic:
    h = Harmonic(
        offset_m=sec.number("offset_m", 0.0),
        amplitude_m=sec.number("amplitude_m", 0.0),
        omega_rad_s=sec.number("omega_rad_s", 0.0),
        phase_rad=sec.number("phase_rad", 0.0),
    )
    sec.finish()
    return h


def load_scenario_world(path: str | Path) -> ScenarioWorld:
    """Read the vehicle's part of a scenario file. Raises VehicleConfigError."""
    path = Path(path)
    f = str(path)
    top = Section(f, "", load_yaml_mapping(path), ("name", "duration_s", "initial_state", "obstacles", "world"))
    name = top.string("name")
    top.ignore(*_SCENARIO_KEYS_OF_THE_COMPANION)
    duration_s = top.number("duration_s", lo=0.0, lo_open=True, hi=3600.0)
    ini = top.section("initial_state", keys=("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s"))
    initial = (
        ini.number("x_m"),
        ini.number("y_m"),
        ini.number("theta_rad", lo=-math.pi, hi=math.pi),
        ini.number("vx_m_s", 0.0),
        ini.number("vy_m_s", 0.0),
        ini.number("theta_rate_rad_s", 0.0),
    )
    ini.finish()
    obstacles: list[WorldObstacle] = []
    ids: set[str] = set()
    sysids: set[int] = set()
    for i, raw in enumerate(top.items("obstacles", [])):
        key = f"obstacles[{i}]"
        by_kind = {"static": ("center_m",), "moving": ("mavlink_sysid", "motion")}
        common = ("id", "kind", "radius_m", "radius_rate_m_s", "radius_accel_m_s2")
        o = Section(f, key, raw, (*common, *by_kind["static"], *by_kind["moving"]))
        if o.data.get("kind") in by_kind:  # the other kind's keys are unknown here
            o.expected = {*common, *by_kind[o.data["kind"]]}
        oid = o.string("id")
        if oid in ids:
            raise VehicleConfigError(f, f"{key}.id", oid, "duplicate obstacle id")
        ids.add(oid)
        o.ignore("beta", "sigma")
        kind = o.string("kind", choices=("static", "moving"))
        radius = o.number("radius_m", lo=0.0, lo_open=True)
        for k in ("radius_rate_m_s", "radius_accel_m_s2"):  # the companion's format allows a radius profile
            if o.number(k, 0.0) != 0.0:
                raise VehicleConfigError(f, o.key(k), o.data[k], "the bundled vehicle models constant radii only",
                                         "0 (a changing radius is flown only by companion simulate)")
        if kind == "static":
            c = o.vector("center_m", 2)
            obstacles.append(WorldObstacle(oid, kind, radius, center_m=(c[0], c[1])))
        else:
            sysid = int(o.number("mavlink_sysid", lo=2, hi=255, integer=True))
            if sysid in sysids:
                raise VehicleConfigError(f, f"{key}.mavlink_sysid", sysid, "duplicate sysid")
            sysids.add(sysid)
            m = o.section("motion", keys=("x", "y"))
            mx, my = _harmonic(m.section("x", keys=_AXIS_KEYS)), _harmonic(m.section("y", keys=_AXIS_KEYS))
            m.finish()
            obstacles.append(WorldObstacle(oid, kind, radius, mavlink_sysid=sysid, motion_x=mx, motion_y=my))
        o.finish()
    world = top.section("world", {}, keys=("ground_y_m",))
    ground_y_m = world.optional_number("ground_y_m")
    world.finish()
    top.finish()
    if ground_y_m is not None and initial[1] < ground_y_m:
        raise VehicleConfigError(f, "initial_state.y_m", initial[1], "start is below the ground", f"[{ground_y_m}, inf)")
    return ScenarioWorld(name, duration_s, initial, tuple(obstacles), ground_y_m, source=f)
