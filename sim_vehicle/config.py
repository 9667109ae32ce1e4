"""``config/vehicle.yaml`` (the airframe, sensors, autopilot and time) and the scenario's world.

The scenario files are the companion's format (documented at the top of ``companion/config/scenario.py``);
this is sim_vehicle's own reader of the parts the vehicle needs: ``initial_state``, ``obstacles`` (with
``motion`` for moving ones), ``world.ground_y_m`` and ``duration_s``. ``reference`` and ``barrier`` are the
companion's and are only accepted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sim_vehicle.errors import Section, VehicleConfigError, load_yaml_mapping

INF = math.inf
DYNAMICS = ("planar", "3d")
PROFILES = ("px4", "ardupilot")
GUID_OPTIONS_MAX = 2**24  # an INT32 parameter sent as a float: exact integers up to 2^24
# ground.impact_speed_m_s must be at least this multiple of autopilot.land_speed_m_s: LAND touches down at
# the land speed (a little faster when it brakes from a faster descent), and a landing is not a collision.
IMPACT_OVER_LAND_SPEED_MIN = 1.5


@dataclass(frozen=True)
class AirframeConfig:
    mass_kg: float = 1.0
    inertia_kg_m2: float = 0.25
    thrust_max_n: float = 40.0
    moment_max_nm: float = 20.0
    gravity_m_s2: float = 9.81
    rate_loop_tau_s: float = 0.02


@dataclass(frozen=True)
class MismatchConfig:
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    thrust_scale: float = 1.0


@dataclass(frozen=True)
class WindConfig:
    force_n: tuple[float, float] = (0.0, 0.0)
    gust_std_n: float = 0.0
    gust_tau_s: float = 1.0


@dataclass(frozen=True)
class TimingConfig:
    control_rate_hz: float = 250.0
    physics_rate_hz: float = 1000.0
    lockstep_timeout_s: float = 0.2
    lockstep_spin_s: float = 0.001

    @property
    def substeps(self) -> int:
        return int(round(self.physics_rate_hz / self.control_rate_hz))


@dataclass(frozen=True)
class SensorConfig:
    position_rate_hz: float = 250.0
    attitude_rate_hz: float = 250.0
    position_noise_m: float = 0.01
    velocity_noise_m_s: float = 0.02
    angle_noise_rad: float = 0.005
    angular_rate_noise_rad_s: float = 0.02
    position_bias_m: tuple[float, float] = (0.0, 0.0)
    velocity_bias_m_s: tuple[float, float] = (0.0, 0.0)
    angle_bias_rad: float = 0.0
    angular_rate_bias_rad_s: float = 0.0


@dataclass(frozen=True)
class AutopilotConfig:
    offboard_loss_timeout_s: float = 0.5
    failsafe_hold_s: float = 3.0
    max_body_rate_rad_s: float = 30.0
    land_speed_m_s: float = 1.0
    disarm_after_land_s: float = 2.0
    hold_kp_per_s2: float = 4.0
    hold_kd_per_s: float = 4.0
    attitude_gain_per_s: float = 10.0
    max_tilt_rad: float = 0.6
    profile: str = "px4"  # px4 | ardupilot: the autopilot the vehicle presents itself as
    ardupilot_guid_options: int = 8  # GUID_OPTIONS (bit 3 = 8: SET_ATTITUDE_TARGET thrust is thrust)
    ardupilot_guid_timeout_s: float = 3.0  # GUID_TIMEOUT: level after this long without a setpoint


@dataclass(frozen=True)
class PlaneConfig:
    """Where the scenario's plane lies in NED: +x along u = (cos h, sin h) (north, east), offset along
    e = (−sin h, cos h) (planar dynamics ignore the offset)."""

    heading_rad: float = 0.0
    offset_m: float = 0.0


@dataclass(frozen=True)
class GustStepConfig:
    """A lateral step force along +e during [start_s, start_s + duration_s) of mission time."""

    force_n: float = 0.0
    start_s: float = 2.0
    duration_s: float = 1.0


@dataclass(frozen=True)
class Dynamics3DConfig:
    roll_inertia_kg_m2: float = 0.25
    yaw_inertia_kg_m2: float = 0.45
    roll_rate_tau_s: float = 0.02
    yaw_rate_tau_s: float = 0.05
    roll_moment_max_nm: float = 20.0
    yaw_moment_max_nm: float = 5.0
    thrust_curve_factor: float = 0.3
    lateral_wind_n: float = 0.0
    gust: GustStepConfig = field(default_factory=GustStepConfig)
    initial_roll_rad: float = 0.0
    initial_yaw_error_rad: float = 0.0
    initial_lateral_m: float = 0.0


@dataclass(frozen=True)
class SecurityConfig:
    """MAVLink 2 signing (``security``). No key: nothing is signed and nothing is checked."""

    signing_key: bytes | None = field(default=None, repr=False)
    require_signing: bool = False
    link_id: int = 0
    key_file: str | None = None

    @property
    def enabled(self) -> bool:
        return self.signing_key is not None


@dataclass(frozen=True)
class VehicleConfig:
    airframe: AirframeConfig = field(default_factory=AirframeConfig)
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    actuator_delay_s: float = 0.0
    wind: WindConfig = field(default_factory=WindConfig)
    ground_impact_speed_m_s: float = 2.0  # > IMPACT_OVER_LAND_SPEED_MIN * autopilot.land_speed_m_s
    timing: TimingConfig = field(default_factory=TimingConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)
    dynamics: str = "planar"  # planar | 3d
    plane: PlaneConfig = field(default_factory=PlaneConfig)
    dynamics_3d: Dynamics3DConfig = field(default_factory=Dynamics3DConfig)
    source: str = field(default="<defaults>", compare=False)


def load_vehicle_config(path: str | Path | None) -> VehicleConfig:
    """Read ``config/vehicle.yaml``; None gives the defaults. Raises VehicleConfigError."""
    if path is None:
        return VehicleConfig()
    path = Path(path)
    f = str(path)
    top = Section(f, "", load_yaml_mapping(path))
    d = VehicleConfig()

    v = top.section("vehicle", {})
    pos = dict(lo=0.0, lo_open=True)
    airframe = AirframeConfig(
        mass_kg=v.number("mass_kg", d.airframe.mass_kg, **pos),
        inertia_kg_m2=v.number("inertia_kg_m2", d.airframe.inertia_kg_m2, **pos),
        thrust_max_n=v.number("thrust_max_n", d.airframe.thrust_max_n, **pos),
        moment_max_nm=v.number("moment_max_nm", d.airframe.moment_max_nm, **pos),
        gravity_m_s2=v.number("gravity_m_s2", d.airframe.gravity_m_s2, **pos),
        rate_loop_tau_s=v.number("rate_loop_tau_s", d.airframe.rate_loop_tau_s, lo=0.0, lo_open=True, hi=1.0),
    )
    dynamics = v.string("dynamics", d.dynamics, choices=DYNAMICS)
    v.finish()

    pl = top.section("plane", {})
    plane = PlaneConfig(
        heading_rad=pl.number("heading_rad", 0.0, lo=-math.pi, hi=math.pi),
        offset_m=pl.number("offset_m", 0.0),
    )
    pl.finish()

    d3 = top.section("dynamics_3d", {})
    dd = d.dynamics_3d
    tau = dict(lo=0.0, lo_open=True, hi=1.0)
    gs = d3.section("gust", {})
    gust = GustStepConfig(
        force_n=gs.number("force_n", dd.gust.force_n),
        start_s=gs.number("start_s", dd.gust.start_s, lo=0.0),
        duration_s=gs.number("duration_s", dd.gust.duration_s, lo=0.0),
    )
    gs.finish()
    dynamics_3d = Dynamics3DConfig(
        roll_inertia_kg_m2=d3.number("roll_inertia_kg_m2", dd.roll_inertia_kg_m2, **pos),
        yaw_inertia_kg_m2=d3.number("yaw_inertia_kg_m2", dd.yaw_inertia_kg_m2, **pos),
        roll_rate_tau_s=d3.number("roll_rate_tau_s", dd.roll_rate_tau_s, **tau),
        yaw_rate_tau_s=d3.number("yaw_rate_tau_s", dd.yaw_rate_tau_s, **tau),
        roll_moment_max_nm=d3.number("roll_moment_max_nm", dd.roll_moment_max_nm, **pos),
        yaw_moment_max_nm=d3.number("yaw_moment_max_nm", dd.yaw_moment_max_nm, **pos),
        thrust_curve_factor=d3.number("thrust_curve_factor", dd.thrust_curve_factor, lo=0.0, hi=1.0),
        lateral_wind_n=d3.number("lateral_wind_n", dd.lateral_wind_n),
        gust=gust,
        initial_roll_rad=d3.number("initial_roll_rad", 0.0, lo=-1.5, hi=1.5),
        initial_yaw_error_rad=d3.number("initial_yaw_error_rad", 0.0, lo=-math.pi, hi=math.pi),
        initial_lateral_m=d3.number("initial_lateral_m", 0.0),
    )
    d3.finish()

    mm = top.section("mismatch", {})
    scale = dict(lo=0.1, hi=10.0)
    mismatch = MismatchConfig(
        mass_scale=mm.number("mass_scale", 1.0, **scale),
        inertia_scale=mm.number("inertia_scale", 1.0, **scale),
        thrust_scale=mm.number("thrust_scale", 1.0, **scale),
    )
    mm.finish()

    act = top.section("actuator", {})
    delay_s = act.number("delay_s", 0.0, lo=0.0, hi=1.0)
    act.finish()

    w = top.section("wind", {})
    fx, fy = w.vector("force_n", 2, [0.0, 0.0])
    wind = WindConfig(
        force_n=(fx, fy),
        gust_std_n=w.number("gust_std_n", 0.0, lo=0.0),
        gust_tau_s=w.number("gust_tau_s", 1.0, **pos),
    )
    w.finish()

    g = top.section("ground", {})
    impact = g.number("impact_speed_m_s", d.ground_impact_speed_m_s, **pos)
    g.finish()

    t = top.section("timing", {})
    control_rate_hz = t.number("control_rate_hz", d.timing.control_rate_hz, lo=0.0, lo_open=True, hi=1000.0)
    physics_rate_hz = t.number("physics_rate_hz", d.timing.physics_rate_hz, lo=0.0, lo_open=True, hi=100000.0)
    ratio = physics_rate_hz / control_rate_hz
    if ratio < 1.0 or abs(ratio - round(ratio)) > 1e-9:
        raise VehicleConfigError(
            f, t.key("physics_rate_hz"), physics_rate_hz,
            f"must be an integer multiple of timing.control_rate_hz = {control_rate_hz:g}",
            f"{control_rate_hz:g} * n, n = 1, 2, ...",
        )
    timing = TimingConfig(
        control_rate_hz=control_rate_hz,
        physics_rate_hz=physics_rate_hz,
        lockstep_timeout_s=t.number("lockstep_timeout_s", d.timing.lockstep_timeout_s, lo=0.0, lo_open=True, hi=10.0),
        lockstep_spin_s=t.number("lockstep_spin_s", d.timing.lockstep_spin_s, lo=0.0, hi=0.01),
    )
    t.finish()

    s = top.section("sensors", {})

    def stream_rate(name: str) -> float:
        rate = s.number(name, control_rate_hz, lo=0.0, lo_open=True, hi=control_rate_hz)
        k = control_rate_hz / rate
        if abs(k - round(k)) > 1e-9:
            raise VehicleConfigError(
                f, s.key(name), rate, f"timing.control_rate_hz / rate must be an integer (control rate "
                f"{control_rate_hz:g} Hz)", f"{control_rate_hz:g} / n, n = 1, 2, ...",
            )
        return rate

    pos_rate = stream_rate("position_rate_hz")
    att_rate = stream_rate("attitude_rate_hz")
    n = s.section("noise", {})
    nonneg = dict(lo=0.0)
    noise = dict(
        position_noise_m=n.number("position_m", 0.01, **nonneg),
        velocity_noise_m_s=n.number("velocity_m_s", 0.02, **nonneg),
        angle_noise_rad=n.number("angle_rad", 0.005, **nonneg),
        angular_rate_noise_rad_s=n.number("angular_rate_rad_s", 0.02, **nonneg),
    )
    n.finish()
    b = s.section("bias", {})
    pb = b.vector("position_m", 2, [0.0, 0.0])
    vb = b.vector("velocity_m_s", 2, [0.0, 0.0])
    bias = dict(
        position_bias_m=(pb[0], pb[1]),
        velocity_bias_m_s=(vb[0], vb[1]),
        angle_bias_rad=b.number("angle_rad", 0.0),
        angular_rate_bias_rad_s=b.number("angular_rate_rad_s", 0.0),
    )
    b.finish()
    sensors = SensorConfig(position_rate_hz=pos_rate, attitude_rate_hz=att_rate, **noise, **bias)
    s.finish()

    a = top.section("autopilot", {})
    da = d.autopilot
    autopilot = AutopilotConfig(
        offboard_loss_timeout_s=a.number("offboard_loss_timeout_s", da.offboard_loss_timeout_s, lo=0.0, lo_open=True, hi=60.0),
        failsafe_hold_s=a.number("failsafe_hold_s", da.failsafe_hold_s, lo=0.0, hi=600.0),
        max_body_rate_rad_s=a.number("max_body_rate_rad_s", da.max_body_rate_rad_s, **pos),
        land_speed_m_s=a.number("land_speed_m_s", da.land_speed_m_s, lo=0.0, lo_open=True, hi=10.0),
        disarm_after_land_s=a.number("disarm_after_land_s", da.disarm_after_land_s, lo=0.0, hi=60.0),
        hold_kp_per_s2=a.number("hold_kp_per_s2", da.hold_kp_per_s2, **pos),
        hold_kd_per_s=a.number("hold_kd_per_s", da.hold_kd_per_s, **pos),
        attitude_gain_per_s=a.number("attitude_gain_per_s", da.attitude_gain_per_s, **pos),
        max_tilt_rad=a.number("max_tilt_rad", da.max_tilt_rad, lo=0.0, lo_open=True, hi=1.5),
        profile=a.string("profile", da.profile, choices=PROFILES),
        ardupilot_guid_options=int(a.number("ardupilot_guid_options", da.ardupilot_guid_options, lo=0,
                                            hi=GUID_OPTIONS_MAX, integer=True)),
        ardupilot_guid_timeout_s=a.number("ardupilot_guid_timeout_s", da.ardupilot_guid_timeout_s, lo=0.0,
                                          lo_open=True, hi=60.0),
    )
    a.finish()
    if impact < IMPACT_OVER_LAND_SPEED_MIN * autopilot.land_speed_m_s:
        raise VehicleConfigError(
            f, g.key("impact_speed_m_s"), impact,
            f"must exceed autopilot.land_speed_m_s = {autopilot.land_speed_m_s:g} by a margin (a LAND "
            f"touchdown would count as a collision)",
            f"[{IMPACT_OVER_LAND_SPEED_MIN:g} * autopilot.land_speed_m_s, inf) = "
            f"[{IMPACT_OVER_LAND_SPEED_MIN * autopilot.land_speed_m_s:g}, inf)",
        )
    security = _security(path, top.section("security", {}))
    top.finish()
    return VehicleConfig(
        airframe=airframe, mismatch=mismatch, actuator_delay_s=delay_s, wind=wind,
        ground_impact_speed_m_s=impact, timing=timing, sensors=sensors, autopilot=autopilot,
        security=security, dynamics=dynamics, plane=plane, dynamics_3d=dynamics_3d, source=f,
    )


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


def _security(path: Path, sec: Section) -> SecurityConfig:
    """security: {signing_key_file: PATH | null, require_signing: bool (default: true with a key), link_id}."""
    f = str(path)
    key_file = sec.raw("signing_key_file", None)
    link_id = int(sec.number("link_id", 0, lo=0, hi=255, integer=True))
    require_raw = sec.raw("require_signing", None)
    sec.finish()
    if require_raw is not None and not isinstance(require_raw, bool):
        raise VehicleConfigError(f, sec.key("require_signing"), require_raw, "must be a boolean",
                                 "true, false, or absent (true with a key)")
    if key_file is None:
        if require_raw:
            raise VehicleConfigError(f, sec.key("require_signing"), require_raw,
                                     "signing cannot be required without security.signing_key_file",
                                     "false without a key file")
        return SecurityConfig(link_id=link_id)
    if not isinstance(key_file, str) or not key_file.strip():
        raise VehicleConfigError(f, sec.key("signing_key_file"), key_file, "must be a file path or null",
                                 "a path (relative to this file's folder) or null")
    key = read_signing_key(key_file, config_file=f, key=sec.key("signing_key_file"))
    return SecurityConfig(signing_key=key, require_signing=True if require_raw is None else require_raw,
                          link_id=link_id, key_file=key_file)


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
    top = Section(f, "", load_yaml_mapping(path))
    name = top.string("name")
    top.ignore(*_SCENARIO_KEYS_OF_THE_COMPANION)
    duration_s = top.number("duration_s", lo=0.0, lo_open=True, hi=3600.0)
    ini = top.section("initial_state")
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
        o = Section(f, key, raw)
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
            m = o.section("motion")
            mx, my = _harmonic(m.section("x")), _harmonic(m.section("y"))
            m.finish()
            obstacles.append(WorldObstacle(oid, kind, radius, mavlink_sysid=sysid, motion_x=mx, motion_y=my))
        o.finish()
    world = top.section("world", {})
    ground_y_m = world.optional_number("ground_y_m")
    world.finish()
    top.finish()
    if ground_y_m is not None and initial[1] < ground_y_m:
        raise VehicleConfigError(f, "initial_state.y_m", initial[1], "start is below the ground", f"[{ground_y_m}, inf)")
    return ScenarioWorld(name, duration_s, initial, tuple(obstacles), ground_y_m, source=f)
