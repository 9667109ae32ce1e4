"""Scenario files (``config/scenarios/*.yaml``): the mission for the companion, the world for the vehicle.

Format (all keys required unless a default is shown)::

    name: a                              # short id used in summaries
    description: "..."                   # optional
    duration_s: 12.0                     # mission length, from t = 0 (OFFBOARD confirmed)
    initial_state:                       # the paper's frame: x right (north), y up, theta from +y toward +x
      {x_m, y_m, theta_rad, vx_m_s, vy_m_s, theta_rate_rad_s}
    reference:
      type: setpoint                     # hover at (x_m, y_m)
      x_m: 6.0
      y_m: 6.0
    # or
    reference:
      type: harmonic                     # per axis: p(t) = offset_m + amplitude_m * cos(omega_rad_s t + phase_rad)
      x: {offset_m: 0.0, amplitude_m: 4.0, omega_rad_s: 1.0, phase_rad: 0.0}
      y: {offset_m: 0.0, amplitude_m: 2.5, omega_rad_s: 0.5, phase_rad: 0.785398}
    barrier:                             # defaults for every obstacle; an obstacle may override either key
      beta: 1.5                          # > 1
      sigma: {kind: sigma1, k1: 1.0, k2_per_m: 1.0, k3: 0.0}   # kind: sigma1 | sigma2 | none
    obstacles:
      - id: disk
        kind: static
        center_m: [3.0, 3.0]
        radius_m: 1.5                    # b(0)
        radius_rate_m_s: 0.0             # optional (default 0): b(t) = radius_m + rate t + accel t^2 / 2
        radius_accel_m_s2: 0.0           # optional (default 0); b > 0 and sigma's rule must hold for all t
                                         # in [0, duration_s] (checked at load, at the smallest b)
      - id: mover
        kind: moving
        radius_m: 0.5
        mavlink_sysid: 101               # the MAVLink system that streams its position (vehicle world -> companion)
        motion:                          # the vehicle's world only: the companion in flight never reads this
          x: {offset_m: 0.0, amplitude_m: 2.5, omega_rad_s: 0.5, phase_rad: 3.141593}
          y: {offset_m: 0.0, amplitude_m: 2.5, omega_rad_s: 0.5, phase_rad: 1.570796}
    world:
      ground_y_m: -10.0                  # the ground plane (null: none)

The sim_vehicle package parses the same file with its own reader (it never imports companion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from companion.config.errors import ConfigError, Section, load_yaml_mapping
from companion.control.spec import (  # the core's spec types, built here
    BarrierConfig,
    HarmonicAxis,
    HarmonicMotion,
    HarmonicReference,
    ObstacleConfig,
    SetpointReference,
    SigmaConfig,
)


@dataclass(frozen=True)
class InitialState:
    x_m: float
    y_m: float
    theta_rad: float
    vx_m_s: float
    vy_m_s: float
    theta_rate_rad_s: float

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.x_m, self.y_m, self.theta_rad, self.vx_m_s, self.vy_m_s, self.theta_rate_rad_s)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    initial_state: InitialState
    reference: SetpointReference | HarmonicReference
    obstacles: tuple[ObstacleConfig, ...]
    ground_y_m: float | None
    source: str = field(default="", compare=False)

    @property
    def static_obstacles(self) -> tuple[ObstacleConfig, ...]:
        return tuple(o for o in self.obstacles if o.kind == "static")

    @property
    def moving_obstacles(self) -> tuple[ObstacleConfig, ...]:
        return tuple(o for o in self.obstacles if o.kind == "moving")


def _axis(sec: Section) -> HarmonicAxis:
    ax = HarmonicAxis(
        offset_m=sec.number("offset_m", 0.0),
        amplitude_m=sec.number("amplitude_m", 0.0),
        omega_rad_s=sec.number("omega_rad_s", 0.0),
        phase_rad=sec.number("phase_rad", 0.0),
    )
    sec.finish()
    return ax


AXIS_KEYS = ("offset_m", "amplitude_m", "omega_rad_s", "phase_rad")
SIGMA_KEYS = ("kind", "k1", "k2_per_m", "k3")
TOP_KEYS = ("name", "description", "duration_s", "initial_state", "reference", "barrier", "obstacles", "world")
INITIAL_KEYS = ("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s")
REFERENCE_KEYS = {"setpoint": ("type", "x_m", "y_m"), "harmonic": ("type", "x", "y")}
_RADIUS_PROFILE = ("radius_rate_m_s", "radius_accel_m_s2")  # optional: b(t) = b0 + rate t + accel t^2 / 2
OBSTACLE_KEYS = {"static": ("id", "kind", "radius_m", "beta", "sigma", "center_m", *_RADIUS_PROFILE),
                 "moving": ("id", "kind", "radius_m", "beta", "sigma", "mavlink_sysid", "motion", *_RADIUS_PROFILE)}


def _motion(sec: Section) -> HarmonicMotion:
    m = HarmonicMotion(x=_axis(sec.section("x", keys=AXIS_KEYS)), y=_axis(sec.section("y", keys=AXIS_KEYS)))
    sec.finish()
    return m


def _sigma(sec: Section) -> SigmaConfig:
    s = SigmaConfig(
        kind=sec.string("kind", "sigma1", choices=("sigma1", "sigma2", "none")),  # type: ignore[arg-type]
        k1=sec.number("k1", 0.0, lo=0.0),
        k2_per_m=sec.number("k2_per_m", 0.0, lo=0.0),
        k3=sec.number("k3", 0.0, lo=0.0),
    )
    sec.finish()
    return s


def _barrier(sec: Section, default: BarrierConfig | None) -> BarrierConfig:
    """Read beta and sigma from ``sec``; keys absent there fall back to ``default`` (if any)."""
    beta = (
        sec.number("beta", lo=1.0, lo_open=True) if (default is None or sec.has("beta")) else default.beta
    )
    sigma = _sigma(sec.section("sigma", keys=SIGMA_KEYS)) if (default is None or sec.has("sigma")) else default.sigma
    return BarrierConfig(beta=beta, sigma=sigma)


def radius_minimum(radius_m: float, rate_m_s: float, accel_m_s2: float, horizon_s: float) -> tuple[float, float]:
    """(t, b) where b(t) = radius_m + rate t + accel t²/2 is smallest on [0, horizon_s] (exact: the ends, and
    the vertex t = −rate/accel when accel > 0 and it lies inside). The earliest such t on a tie."""
    cands = [0.0, horizon_s]
    if accel_m_s2 > 0.0:
        tv = -rate_m_s / accel_m_s2
        if 0.0 < tv < horizon_s:
            cands.insert(1, tv)
    best = (0.0, radius_m)
    for t in cands:
        b = radius_m + rate_m_s * t + 0.5 * accel_m_s2 * t * t
        if b < best[1]:
            best = (t, b)
    return best


def _first_zero(b0: float, rate: float, accel: float, t_hi: float) -> float:
    """The first t in (0, t_hi] with b(t) = 0, given b(0) > 0 ≥ b(t_hi) (bisection on the exact polynomial)."""
    lo, hi = 0.0, t_hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if b0 + rate * mid + 0.5 * accel * mid * mid > 0.0:
            lo = mid
        else:
            hi = mid
    return hi


def check_barrier_rules(file: str, key: str, barrier: BarrierConfig, radius_m: float, *,
                        radius_rate_m_s: float = 0.0, radius_accel_m_s2: float = 0.0, horizon_s: float = 0.0,
                        obstacle_id: str | None = None) -> None:
    """σ's rules from math.md: k1σ k2σ > 0, k1σ < (β−1) b² (strict), k3σ ≥ 0; with a radius that changes,
    b > 0 and k1σ < (β−1) b² at the smallest b over [0, horizon_s]."""
    name = f"obstacle {obstacle_id!r}: " if obstacle_id is not None else ""
    varies = radius_rate_m_s != 0.0 or radius_accel_m_s2 != 0.0
    t_min, b_min = radius_minimum(radius_m, radius_rate_m_s, radius_accel_m_s2, horizon_s) if varies else (0.0, radius_m)
    profile = (f" (radius_m {radius_m:g}, radius_rate_m_s {radius_rate_m_s:g}, radius_accel_m_s2 "
               f"{radius_accel_m_s2:g}, over duration_s {horizon_s:g})")
    if varies and not b_min > 0.0:
        t0 = _first_zero(radius_m, radius_rate_m_s, radius_accel_m_s2, t_min)
        raise ConfigError(
            file, f"{key}.radius_rate_m_s", radius_rate_m_s,
            f"{name}the radius reaches 0 at t = {t0:.6g} s (b = {b_min:.6g} m at t = {t_min:.6g} s){profile}",
            "a profile with b(t) > 0 over [0, duration_s]",
        )
    s = barrier.sigma
    if s.kind == "none":
        return
    if not (s.k1 * s.k2_per_m > 0):
        raise ConfigError(file, f"{key}.sigma.k1*k2_per_m", s.k1 * s.k2_per_m, "sigma needs k1*k2 > 0", "(0, inf)")
    bound = (barrier.beta - 1.0) * b_min**2
    if not s.k1 < bound:
        if not varies:
            raise ConfigError(
                file, f"{key}.sigma.k1", s.k1, f"must be < (beta-1)*radius^2 = {bound:.6g}", f"(0, {bound:.6g})"
            )
        raise ConfigError(
            file, f"{key}.sigma.k1", s.k1,
            f"{name}must be < (beta-1)*b^2 = {bound:.6g} at t = {t_min:.6g} s, where the radius is smallest, "
            f"b = {b_min:.6g} m (beta {barrier.beta:g}){profile}",
            f"(0, {bound:.6g})",
        )


def _initial_state(ini: Section) -> InitialState:
    initial = InitialState(
        x_m=ini.number("x_m"),
        y_m=ini.number("y_m"),
        theta_rad=ini.number("theta_rad", lo=-math.pi, hi=math.pi),
        vx_m_s=ini.number("vx_m_s", 0.0),
        vy_m_s=ini.number("vy_m_s", 0.0),
        theta_rate_rad_s=ini.number("theta_rate_rad_s", 0.0),
    )
    ini.finish()
    return initial


def _reference(ref: Section) -> SetpointReference | HarmonicReference:
    rtype = ref.string("type", choices=("setpoint", "harmonic"))
    ref.expected = set(REFERENCE_KEYS[rtype])  # the other type's keys are unknown here
    if rtype == "setpoint":
        reference: SetpointReference | HarmonicReference = SetpointReference(
            x_m=ref.number("x_m"), y_m=ref.number("y_m")
        )
    else:
        reference = HarmonicReference(motion=_motion(ref))
    ref.finish()
    return reference


def _obstacle(path: Path, i: int, raw: Any, default_barrier: BarrierConfig, duration_s: float, ids: set[str],
              sysids: set[int]) -> ObstacleConfig:
    """``obstacles[i]``; its id (and a moving one's sysid) must not be in ``ids`` (``sysids``), which it joins."""
    f = str(path)
    key = f"obstacles[{i}]"
    o = Section(path, key, raw, set().union(*OBSTACLE_KEYS.values()))
    if o.data.get("kind") in OBSTACLE_KEYS:
        o.expected = set(OBSTACLE_KEYS[o.data["kind"]])  # the other kind's keys are unknown here
    oid = o.string("id")
    if oid in ids:
        raise ConfigError(f, f"{key}.id", oid, "duplicate obstacle id")
    ids.add(oid)
    kind = o.string("kind", choices=("static", "moving"))
    radius = o.number("radius_m", lo=0.0, lo_open=True)
    rate = o.number("radius_rate_m_s", 0.0)
    accel = o.number("radius_accel_m_s2", 0.0)
    barrier = _barrier(o, default_barrier)
    check_barrier_rules(f, key, barrier, radius, radius_rate_m_s=rate, radius_accel_m_s2=accel,
                        horizon_s=duration_s, obstacle_id=oid)
    profile = dict(radius_rate_m_s=rate, radius_accel_m_s2=accel)
    if kind == "static":
        center = o.vector("center_m", 2)
        obstacle = ObstacleConfig(oid, "static", radius, barrier, center_m=(center[0], center[1]), **profile)
    else:
        sysid = int(o.number("mavlink_sysid", lo=2, hi=255, integer=True))
        if sysid in sysids:
            raise ConfigError(f, f"{key}.mavlink_sysid", sysid, "duplicate sysid")
        sysids.add(sysid)
        motion = _motion(o.section("motion", keys=("x", "y")))
        obstacle = ObstacleConfig(oid, "moving", radius, barrier, mavlink_sysid=sysid, motion=motion, **profile)
    o.finish()
    return obstacle


def _check_start(f: str, initial: InitialState, obstacles: list[ObstacleConfig], ground_y_m: float | None) -> None:
    """The start must be above the ground and outside every physical disk (the barrier's own ĝ(0) ≥ 0,
    ĥ(0) > 0 checks belong to the controller, which knows γ_h and σ)."""
    if ground_y_m is not None and initial.y_m < ground_y_m:
        raise ConfigError(f, "initial_state.y_m", initial.y_m, "start is below the ground", f"[{ground_y_m}, inf)")
    for i, ob in enumerate(obstacles):
        c = obstacle_center_at(ob, 0.0)
        d = math.hypot(initial.x_m - c[0], initial.y_m - c[1])
        if d <= ob.radius_m:
            where = "center_m" if ob.kind == "static" else "centre at t = 0"
            raise ConfigError(
                f, f"obstacles[{i}]", {"id": ob.id, where: [c[0], c[1]], "radius_m": ob.radius_m},
                f"the start ({initial.x_m}, {initial.y_m}) lies inside the obstacle "
                f"(distance {d:.3f} m <= radius_m {ob.radius_m} m)",
                f"a centre farther than radius_m = {ob.radius_m} m from the start",
            )


def load_scenario(path: str | Path) -> Scenario:
    """Parse and validate a scenario file. Raises ConfigError naming file, key, value and range."""
    path = Path(path)
    top = Section(path, "", load_yaml_mapping(path), TOP_KEYS)
    f = str(path)
    name = top.string("name")
    description = top.string("description", "")
    duration_s = top.number("duration_s", lo=0.0, lo_open=True, hi=3600.0)

    initial = _initial_state(top.section("initial_state", keys=INITIAL_KEYS))
    reference = _reference(top.section("reference", keys=set().union(*REFERENCE_KEYS.values())))
    default_barrier = _barrier(top.section("barrier", keys=("beta", "sigma")), None)
    obstacles: list[ObstacleConfig] = []
    ids: set[str] = set()
    sysids: set[int] = set()
    for i, raw in enumerate(top.items("obstacles", [])):
        obstacles.append(_obstacle(path, i, raw, default_barrier, duration_s, ids, sysids))

    world = top.section("world", {}, keys=("ground_y_m",))
    ground = world.raw("ground_y_m", None)
    ground_y_m = None if ground is None else world.number("ground_y_m")
    world.finish()
    top.finish()

    _check_start(f, initial, obstacles, ground_y_m)
    return Scenario(
        name=name,
        description=description,
        duration_s=duration_s,
        initial_state=initial,
        reference=reference,
        obstacles=tuple(obstacles),
        ground_y_m=ground_y_m,
        source=f,
    )


def harmonic_position(ax: HarmonicAxis, t_s: float) -> float:
    return ax.offset_m + ax.amplitude_m * math.cos(ax.omega_rad_s * t_s + ax.phase_rad)


def obstacle_center_at(ob: ObstacleConfig, t_s: float) -> tuple[float, float]:
    if ob.kind == "static":
        assert ob.center_m is not None
        return ob.center_m
    assert ob.motion is not None
    return (harmonic_position(ob.motion.x, t_s), harmonic_position(ob.motion.y, t_s))
