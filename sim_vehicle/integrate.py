"""The plant through one control period: the setpoint in effect (the companion's, or the autopilot's own in
HOLD / LAND / ArduPilot GUIDED levelling), wind and gusts, ``substeps`` RK4 steps on the physics grid, one
truth row before each step. Planar or 3D (``vehicle.dynamics``); :func:`build_plant` makes either with its
sensors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim_vehicle.autopilot import (
    ardupilot_linearised_command,
    MODE_LAND,
    MODE_OFFBOARD,
    Autopilot,
    Setpoint,
    State3D,
    climb_rate_demand,
    hold_3d,
    level_3d,
    level_planar,
    vertical_thrust_n,
)
from sim_vehicle.clock import VehicleClock
from sim_vehicle.config import ScenarioWorld, VehicleConfig
from sim_vehicle.frames import wrap_angle_rad
from sim_vehicle.physics import Plant, PlantParams
from sim_vehicle.physics3d import (
    PlaneFrame,
    Plant3D,
    Plant3DParams,
    command_for_thrust,
    quat_from_euler,
    thrust_from_command,
)
from sim_vehicle.sensors import Sensors, Sensors3D
from sim_vehicle.truth import TruthLog
from sim_vehicle.world import World


def build_plant(cfg: VehicleConfig, scenario: ScenarioWorld, frame: PlaneFrame,
                sensor_seed: object) -> tuple[Any, Any]:
    """(plant, sensors) at the scenario's initial state: planar, or 3D placed in the plane."""
    if cfg.dynamics != "3d":
        plant = Plant(PlantParams.from_config(cfg), scenario.initial_state, scenario.ground_y_m,
                      cfg.ground_impact_speed_m_s)
        return plant, Sensors(cfg.sensors, sensor_seed)
    d3 = cfg.dynamics_3d
    x0, y0, th0, vx0, vy0, w0 = scenario.initial_state
    plant = Plant3D(
        Plant3DParams.from_config(cfg), frame.to_ned(x0, y0, d3.initial_lateral_m), frame.velocity_to_ned(vx0, vy0),
        quat_from_euler(d3.initial_roll_rad, -th0, cfg.plane.heading_rad + d3.initial_yaw_error_rad),
        (0.0, -w0, 0.0), scenario.ground_y_m, cfg.ground_impact_speed_m_s)
    return plant, Sensors3D(cfg.sensors, sensor_seed, frame.un, frame.ue)


class PeriodIntegrator:
    """Integrates the plant period by period and writes the truth log (``truth``, set when the server opens).
    ``gust`` is the in-plane gust force (N), a first-order Gauss-Markov process updated once a period."""

    def __init__(self, cfg: VehicleConfig, autopilot: Autopilot, plant: Any, clock: VehicleClock, world: World,
                 frame: PlaneFrame, wind_rng: np.random.Generator) -> None:
        self.cfg, self.autopilot, self.plant, self.clock = cfg, autopilot, plant, clock
        self.world, self.frame, self.wind_rng = world, frame, wind_rng
        self.dynamics_3d = cfg.dynamics == "3d"
        self.ardupilot = cfg.autopilot.profile == "ardupilot"
        self.truth: TruthLog | None = None
        self.gust = [0.0, 0.0]
        self.thrust_n_per_unit = cfg.airframe.thrust_max_n * cfg.mismatch.thrust_scale
        self.thrust_curve_k = cfg.dynamics_3d.thrust_curve_factor if self.dynamics_3d else 0.0
        self.max_abs_lateral_m = self.max_abs_roll_rad = self.max_abs_heading_error_rad = 0.0
        self._last_sp = Setpoint(0.0, 0.0)

    def start_gusts(self) -> None:
        """At mission start: the gusts' first draw (a function of the seed alone)."""
        gs = self.cfg.wind.gust_std_n
        self.gust = [gs * v for v in self.wind_rng.standard_normal(2).tolist()]

    def update_gust(self) -> None:
        w = self.cfg.wind
        if w.gust_std_n <= 0.0:
            return
        a = math.exp(-self.clock.period_s / w.gust_tau_s)
        b = w.gust_std_n * math.sqrt(1.0 - a * a)
        n = self.wind_rng.standard_normal(2).tolist()
        self.gust = [a * self.gust[0] + b * n[0], a * self.gust[1] + b * n[1]]

    def current_setpoint(self, t_s: float) -> Setpoint:
        ap = self.autopilot
        if ap.mode == MODE_OFFBOARD and (not self.ardupilot or (self.dynamics_3d and ap.thrust_is_thrust()
                                                               and not ap.levelling)):
            return ap.offboard_setpoint_at(t_s)
        return self._last_sp

    def _period_setpoint(self, companion: bool) -> tuple[bool, Setpoint, int]:
        """(read the setpoint again at every tick, the setpoint at the period's start, the mission start
        tick). The companion's setpoints are read at every tick only with an actuator delay (a delayed
        setpoint can take effect mid-period); the autopilot's own (``_last_sp``) hold for the period."""
        start = self.clock.mission_start_tick
        assert start is not None
        delayed = companion and self.cfg.actuator_delay_s > 0.0
        sp = self.autopilot.offboard_setpoint_at(self.clock.tick * self.clock.dt_s) if companion else self._last_sp
        return delayed, sp, start

    def integrate_period(self) -> None:
        if self.dynamics_3d:
            self._integrate_period_3d()
        else:
            self._integrate_period_planar()

    # ------------------------------------------------------------------------------- planar
    def _integrate_period_planar(self) -> None:
        ap, plant, truth, world, clock = self.autopilot, self.plant, self.truth, self.world, self.clock
        assert truth is not None
        motors_on = ap.armed
        offboard = ap.mode == MODE_OFFBOARD
        if offboard and self.ardupilot:
            # ArduPilot GUIDED: levelling without setpoints, thrust as a climb rate without GUID_OPTIONS bit 3
            self._last_sp = self._ardupilot_planar_setpoint()
            offboard = False
        if not offboard:
            if ap.mode != MODE_OFFBOARD:
                self._last_sp = ap.hold_or_land_command(plant.state, plant.on_ground)
        w = self.cfg.wind
        fx = w.force_n[0] + self.gust[0]
        fy = w.force_n[1] + self.gust[1]
        delayed, sp, start = self._period_setpoint(offboard)
        dt = clock.dt_s
        mode, armed = ap.mode, ap.armed
        ms_per_tick, f_per_unit = clock.ms_per_tick, self.thrust_n_per_unit
        row, clearances, step = truth.row, world.clearances, plant.step
        for _ in range(clock.substeps):
            if delayed:
                sp = ap.offboard_setpoint_at(clock.tick * dt)
            tick = clock.tick
            t_m = (tick - start) * dt
            centers, clear = clearances(plant.x, plant.y, t_m)
            thrust_n = f_per_unit * sp.thrust
            if motors_on:
                thrust_n = plant.clip_thrust(thrust_n)
                moment = plant.moment_nm(sp.pitch_rate_rad_s)
            else:
                thrust_n = moment = 0.0
            row(t_m, tick * ms_per_tick, (plant.x, plant.y, plant.theta, plant.vx, plant.vy, plant.w), thrust_n,
                moment, mode, armed, centers, clear)
            step(dt, sp.thrust * f_per_unit, sp.pitch_rate_rad_s, fx, fy, motors_on)
            clock.tick = tick + 1
        self.update_gust()

    def _ardupilot_planar_setpoint(self) -> Setpoint:
        ap, plant, af = self.autopilot, self.plant, self.cfg.airframe
        t_s = self.clock.vehicle_time_s()
        if ap.guided_levelling(t_s):
            f, q_sp = level_planar(self.cfg.autopilot, af, plant.state)
            return Setpoint(min(max(f / af.thrust_max_n, 0.0), 1.0), q_sp)
        sp = ap.offboard_setpoint_at(t_s)
        if ap.thrust_is_thrust():
            return sp
        f = vertical_thrust_n(self.cfg.autopilot, af, climb_rate_demand(sp.thrust), plant.vy, math.cos(plant.theta))
        return Setpoint(min(max(f / af.thrust_max_n, 0.0), 1.0), sp.pitch_rate_rad_s, sp.roll_rate_rad_s,
                        sp.yaw_rate_rad_s)

    # ------------------------------------------------------------------------------- 3D
    def _state3d(self) -> State3D:
        pl, fr = self.plant, self.frame
        x, y, lat = fr.from_ned(pl.n, pl.e, pl.d)
        roll, pitch, yaw = pl.euler()
        w, qx, qy, qz = pl.q
        # thrust direction −R e_z in NED, then along u, along e, up
        tn, te, td = -2.0 * (qx * qz + w * qy), -2.0 * (qy * qz - w * qx), -(1.0 - 2.0 * (qx * qx + qy * qy))
        return State3D(x=x, y=y, vx=pl.vn * fr.un + pl.ve * fr.ue, vy=-pl.vd, lateral=lat,
                       v_lateral=pl.vn * fr.en + pl.ve * fr.ee, roll=roll, pitch=pitch, yaw=yaw,
                       thrust_dir=(tn * fr.un + te * fr.ue, tn * fr.en + te * fr.ee, -td))

    def command_for(self, f_n: float) -> float:
        """The normalised command the autopilot's own controllers send for a thrust (nominal airframe)."""
        return command_for_thrust(f_n, self.cfg.airframe.thrust_max_n, self.thrust_curve_k)

    def _own_setpoint_3d(self) -> Setpoint:
        """The setpoint flown in this period when it is not the companion's: HOLD, LAND, or (ArduPilot)
        GUIDED levelling or the climb-rate reading of the thrust."""
        ap, plant, c, af = self.autopilot, self.plant, self.cfg.autopilot, self.cfg.airframe
        s = self._state3d()
        if ap.mode == MODE_OFFBOARD:
            t_s = self.clock.vehicle_time_s()
            if ap.guided_levelling(t_s):
                f, (p, q, r) = level_3d(c, af, s)
                return Setpoint(self.command_for(f), q, p, r)
            sp = ap.offboard_setpoint_at(t_s)
            f = vertical_thrust_n(c, af, climb_rate_demand(sp.thrust), s.vy, s.thrust_dir[2])
            return Setpoint(self.command_for(f), sp.pitch_rate_rad_s, sp.roll_rate_rad_s, sp.yaw_rate_rad_s)
        if ap.mode == MODE_LAND and plant.on_ground:
            return Setpoint(0.0, 0.0)
        if ap._hold_target is None:
            ap._hold_target = (s.x, s.y)
        f, (p, q, r) = hold_3d(c, af, s, ap._hold_target, ap.mode == MODE_LAND, self.cfg.plane.heading_rad)
        return Setpoint(self.command_for(f), q, p, r)

    def _integrate_period_3d(self) -> None:
        ap, plant, fr, clock = self.autopilot, self.plant, self.frame, self.clock
        assert self.truth is not None
        motors_on = ap.armed
        companion = ap.mode == MODE_OFFBOARD and ap.thrust_is_thrust() and not ap.guided_levelling(
            clock.vehicle_time_s())
        if not companion:
            self._last_sp = self._own_setpoint_3d()
        delayed, sp, start = self._period_setpoint(companion)
        dt = clock.dt_s
        mode, armed = ap.mode, ap.armed
        w, d3 = self.cfg.wind, self.cfg.dynamics_3d
        fx_plane = w.force_n[0] + self.gust[0]
        fy_plane = w.force_n[1] + self.gust[1]
        fmax, k = self.plant.p.thrust_max_n, self.thrust_curve_k
        linearise = companion and self.cfg.autopilot.profile == "ardupilot"  # ArduPilot's mixer inverts its curve
        g = d3.gust
        for _ in range(clock.substeps):
            if delayed:
                sp = ap.offboard_setpoint_at(clock.tick * dt)
            tick = clock.tick
            t_m = (tick - start) * dt
            f_lat = d3.lateral_wind_n
            if g.force_n != 0.0 and g.start_s <= t_m + 1e-12 < g.start_s + g.duration_s:
                f_lat += g.force_n
            f_ext = (fx_plane * fr.un + f_lat * fr.en, fx_plane * fr.ue + f_lat * fr.ee, -fy_plane)
            rates = (sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s)
            u = ardupilot_linearised_command(sp.thrust, k) if linearise else sp.thrust
            thrust_n = thrust_from_command(u, fmax, k) if motors_on else 0.0
            self._truth_row_3d(t_m, tick, rates, thrust_n, motors_on, mode, armed)
            plant.step(dt, thrust_n, rates, f_ext, motors_on)
            clock.tick = tick + 1
        self.update_gust()

    def _truth_row_3d(self, t_m: float, tick: int, rates: tuple[float, float, float], thrust_n: float,
                      motors_on: bool, mode: str, armed: bool) -> None:
        plant = self.plant
        state, lat, (roll, pitch, yaw) = plant.plane_state(self.frame)
        centers, clear = self.world.clearances(state[0], state[1], t_m)
        moment = plant.moments_nm(rates, motors_on)[1] if motors_on else 0.0
        herr = wrap_angle_rad(yaw - self.cfg.plane.heading_rad)
        if abs(lat) > self.max_abs_lateral_m:
            self.max_abs_lateral_m = abs(lat)
        if abs(roll) > self.max_abs_roll_rad:
            self.max_abs_roll_rad = abs(roll)
        if abs(herr) > self.max_abs_heading_error_rad:
            self.max_abs_heading_error_rad = abs(herr)
        assert self.truth is not None
        self.truth.row(t_m, tick * self.clock.ms_per_tick, state, thrust_n, moment, mode, armed, centers, clear,
                       (plant.n, plant.e, plant.d, lat, roll, pitch, yaw, herr))

    # ------------------------------------------------------------------------------- the last row
    def final_truth_row(self) -> None:
        """The state at the end (the server closes after the last period): one more truth row."""
        sp, motors_on = self.current_setpoint(self.clock.tick * self.clock.dt_s), self.autopilot.armed
        if self.dynamics_3d:
            rates = (sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s)
            f = thrust_from_command(sp.thrust, self.plant.p.thrust_max_n, self.thrust_curve_k) if motors_on else 0.0
            self._truth_row_3d(self.clock.mission_time_s(), self.clock.tick, rates, f, motors_on,
                               self.autopilot.mode, self.autopilot.armed)
            return
        plant = self.plant
        t_m = self.clock.mission_time_s()
        centers, clear = self.world.clearances(plant.x, plant.y, t_m)
        thrust_n = plant.clip_thrust(sp.thrust * self.thrust_n_per_unit) if motors_on else 0.0
        assert self.truth is not None
        self.truth.row(t_m, self.clock.tick * self.clock.ms_per_tick, plant.state, thrust_n,
                       plant.moment_nm(sp.pitch_rate_rad_s, motors_on), self.autopilot.mode,
                       self.autopilot.armed, centers, clear)
