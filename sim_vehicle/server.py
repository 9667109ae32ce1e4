"""The bundled vehicle: a PX4 (or ArduCopter, ``autopilot.profile``) autopilot on an onboard link, with the
planar or the 3D plant (``vehicle.dynamics``). This module holds the time loop and wires the parts:

- ``endpoints.py``: the MAVLink transports (``--connect`` and ``--gcs`` URLs, the ``tcpin:`` server);
- ``clock.py``: vehicle time on the physics grid, and how a period's wait ends (lockstep or paced);
- ``streams.py``: what the vehicle sends (telemetry, slow streams, answers), signed when there is a key;
- ``commands.py`` (with ``params.py``): what it does with what it receives;
- ``integrate.py``: the plant through one period, and the truth log.

One thread. Each control period (vehicle time T): autopilot checks → telemetry stamped T (obstacles'
LOCAL_POSITION_NED, the vehicle's LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, in that order, in one
datagram) → wait (lockstep: for the setpoint stamped T, or a wall-clock timeout; otherwise: paced to the
wall clock at the speed-up factor), handling every inbound message as it arrives → integrate [T, T + dt]
on the physics grid (RK4), writing the truth log. See docs/interfaces.md.

MAVLink 2 signing (``security`` in config/vehicle.yaml, mavlink.md "Security"): with a key every frame sent
is signed (the vehicle's and its obstacles' streams); with ``require_signing`` every inbound frame that is
unsigned, badly signed or a replay (timestamp not newer than the last accepted on its (link id, sysid,
compid) stream) is counted and dropped before any handler sees it: no effect, no COMMAND_ACK (the reference
C library drops such a frame inside its parser, so PX4 and ArduPilot answer nothing either).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sim_vehicle import endpoints as transport
from sim_vehicle.autopilot import Autopilot
from sim_vehicle.clock import Pacer, TimeMode, VehicleClock
from sim_vehicle.commands import CommandHandler
from sim_vehicle.config import ScenarioWorld, VehicleConfig
from sim_vehicle.endpoints import Batch, Endpoint
from sim_vehicle import periodtrace
from sim_vehicle.tlog import TlogWriter
from sim_vehicle.fastpack import SignatureVerifier
from sim_vehicle.integrate import PeriodIntegrator, build_plant
from sim_vehicle.params import ParamTable
from sim_vehicle.physics3d import PlaneFrame
from sim_vehicle.streams import TelemetryStreams
from sim_vehicle.truth import COLUMNS_3D, TruthLog, write_summary
from sim_vehicle.world import World

__all__ = ["Injections", "TimeMode", "VehicleServer"]

log = logging.getLogger("sim_vehicle")


@dataclass(frozen=True)
class Injections:
    """Faults for the companion's session tests (``--inject``)."""

    refuse_arm: bool = False
    refuse_mode: bool = False
    mute_position: bool = False
    mute_attitude: bool = False
    silence_after_s: float | None = None
    silence_after_mission_s: float | None = None  # wall time from mission start (independent of start-up time)


def tlog_name(endpoint_name: str) -> str:
    """The .tlog of an endpoint in OUT: vehicle.tlog for --connect ("link"), vehicle-gcs1.tlog, ... for --gcs."""
    return "vehicle.tlog" if endpoint_name == "link" else f"vehicle-{endpoint_name}.tlog"


class VehicleServer:
    """The bundled vehicle. ``open()`` binds the endpoints; ``run()`` loops until stopped; ``close()``.

    The parts: ``clock``, ``pacer``, ``plant``, ``autopilot``, ``streams`` (outbound), ``commands`` (inbound),
    ``integrator`` (the plant and the truth log), ``param_table``, ``endpoints``."""

    def __init__(self, cfg: VehicleConfig, scenario: ScenarioWorld, connect_urls: list[str], out_dir: str | Path,
                 *, seed: int = 0, time_mode: TimeMode = TimeMode(), duration_s: float | None = None,
                 inject: Injections = Injections(), wall_clock: Callable[[], float] = time.monotonic,
                 unix_clock: Callable[[], float] = time.time, tlog: bool = False) -> None:
        self.cfg, self.scenario, self.out_dir, self.seed = cfg, scenario, Path(out_dir), int(seed)
        self.time_mode, self.duration_s, self.inject, self.wall = time_mode, duration_s, inject, wall_clock
        self.endpoints = [Endpoint(u, "link" if i == 0 else f"gcs{i}") for i, u in enumerate(connect_urls)]
        self.tlog = tlog  # OUT/vehicle.tlog (--connect), OUT/vehicle-gcsN.tlog (each --gcs): every frame, both ways
        t = cfg.timing
        self.clock = VehicleClock(t.physics_rate_hz, t.substeps)
        self.pacer = Pacer(time_mode, self.clock.period_s, t.lockstep_timeout_s, t.lockstep_spin_s,
                           cfg.autopilot.offboard_loss_timeout_s, wall_clock)
        self.dynamics_3d = cfg.dynamics == "3d"
        self.ardupilot = cfg.autopilot.profile == "ardupilot"
        # the plane in NED; the planar vehicle ignores the offset, at heading 0 it keeps its own frames path
        self.frame = PlaneFrame(cfg.plane, use_offset=self.dynamics_3d)
        self.world = World(scenario)
        # sensors before mission start, sensors from mission start, wind, sensors from the noise anchor on
        self._seed_children = np.random.SeedSequence(self.seed).spawn(4)
        self.plant, self.sensors = build_plant(cfg, scenario, self.frame, self._seed_children[0])
        # lockstep: messages that came after the awaited setpoint belong to the next period
        self._held_back: list[Any] = []
        self.autopilot = Autopilot(cfg.autopilot, cfg.airframe, refuse_arm=inject.refuse_arm,
                                   refuse_mode=inject.refuse_mode, actuator_delay_s=cfg.actuator_delay_s)
        self.integrator = PeriodIntegrator(cfg, self.autopilot, self.plant, self.clock, self.world, self.frame,
                                           np.random.default_rng(self._seed_children[2]))
        self._batch = Batch()
        self.streams = TelemetryStreams(cfg, scenario, self.world, self.frame, self.clock, self.autopilot,
                                        self.plant, self.sensors, self._batch, inject.mute_position,
                                        inject.mute_attitude, unix_clock)
        self.streams.noise_anchor_seed = self._seed_children[3]
        sec = cfg.security
        verifier = SignatureVerifier(sec.signing_key, self.streams.mav.signing) if sec.enabled else None
        self.param_table = ParamTable(cfg, self.autopilot, self.integrator.thrust_curve_k)
        self.commands = CommandHandler(self.autopilot, self.plant, self.clock, self.pacer, self.streams,
                                       self.param_table, self.ardupilot, verifier,
                                       sec.enabled and sec.require_signing)
        self.stop_requested = False
        self.exit_reason = "running"
        self._wall0 = 0.0
        self._wall_mission0: float | None = None
        self._wall_end: float | None = None
        self._closed = False
        # how this process is scheduled (sim-vehicle --rt-priority, sim_vehicle/realtime.py); in the summary
        self.scheduling: dict[str, Any] = {"policy": "normal", "priority": 0, "refused": None}
        # opt-in diagnostic of long real-time periods (SIM_VEHICLE_PERIOD_TRACE=1, sim_vehicle/periodtrace.py)
        self.trace: periodtrace.PeriodTrace | None = None

    # ----------------------------------------------------------------------------------- the parts' state
    # The in-process tests set these on the server (tests/test_sim_*.py); each lives in one part.
    @property
    def tick(self) -> int:
        return self.clock.tick

    @property
    def substeps(self) -> int:
        return self.clock.substeps

    @property
    def rejected_v1(self) -> int:
        return self.commands.rejected_v1

    @tick.setter
    def tick(self, value: int) -> None:
        self.clock.tick = value

    @property
    def mission_start_tick(self) -> int | None:
        return self.clock.mission_start_tick

    @mission_start_tick.setter
    def mission_start_tick(self, value: int | None) -> None:
        self.clock.mission_start_tick = value

    @property
    def truth(self) -> TruthLog | None:
        return self.integrator.truth

    @truth.setter
    def truth(self, value: TruthLog | None) -> None:
        self.integrator.truth = value

    @property
    def unix_clock(self) -> Callable[[], float]:
        return self.streams.unix_clock

    @unix_clock.setter
    def unix_clock(self, value: Callable[[], float]) -> None:
        self.streams.unix_clock = value

    def vehicle_time_s(self) -> float:
        return self.clock.vehicle_time_s()

    def time_boot_ms(self, tick: int | None = None) -> int:
        return self.clock.time_boot_ms(tick)

    def mission_time_s(self, tick: int | None = None) -> float:
        return self.clock.mission_time_s(tick)

    # ----------------------------------------------------------------------------------- lifecycle
    def open(self) -> None:
        for ep in self.endpoints:
            ep.authenticate_peers = self.commands.require_signing
            try:
                ep.open()
            except OSError as exc:  # name the endpoint (--connect or a --gcs) that could not be opened
                raise OSError(exc.errno, f"cannot open {ep.url!r}: {exc.strerror or exc}") from None
            if self.tlog:
                ep.tlog = TlogWriter(self.out_dir / tlog_name(ep.name))
        self.truth = TruthLog(self.out_dir, self.world.ids, COLUMNS_3D if self.dynamics_3d else ())
        if periodtrace.enabled() and not self.time_mode.lockstep:
            self._open_trace()
        self._wall0 = self.wall()
        self.pacer.next_deadline = self._wall0
        log.info(
            "ready: scenario %s, %s dynamics, %s autopilot, link %s%s, %s, seed %d, control %g Hz, physics %g Hz, "
            "signing %s, out %s", self.scenario.name, self.cfg.dynamics, self.cfg.autopilot.profile,
            self.endpoints[0].url,
            "".join(f", gcs {e.url}" for e in self.endpoints[1:]), self.time_mode.describe(), self.seed,
            self.cfg.timing.control_rate_hz, self.cfg.timing.physics_rate_hz,
            self.commands.signing_counters()["signing"], self.out_dir,
        )

    def _open_trace(self) -> None:
        tr = self.trace = periodtrace.PeriodTrace()
        tr.label = lambda: {"unix_s": round(time.time(), 4), "mission_t_s": round(self.clock.mission_time_s(), 3),
                            "time_boot_ms": self.clock.time_boot_ms()}
        self.truth._f = periodtrace.TimedWrites(self.truth._f, tr, "io_truth")
        for ep in self.endpoints:
            if ep.tlog is not None:
                ep.tlog._fh = periodtrace.TimedWrites(ep.tlog._fh, tr, "io_tlog")
        for h in logging.getLogger().handlers:
            if isinstance(h, logging.FileHandler):
                h.stream = periodtrace.TimedWrites(h.stream, tr, "io_log")

    def request_stop(self, reason: str = "signal") -> None:
        if not self.stop_requested:
            self.stop_requested = True
            self.exit_reason = reason

    def run(self, max_periods: int | None = None) -> None:
        n = 0
        while not self.stop_requested:
            self.step_period()
            n += 1
            if max_periods is not None and n >= max_periods:
                self.request_stop("max_periods")

    def close(self) -> dict[str, Any]:
        """Flush the truth log, write truth_summary.json, close the endpoints. Idempotent."""
        if self._closed:
            return self.summary()
        self._closed = True
        self._wall_end = self.wall()
        if self.truth is not None:
            if self.clock.mission_start_tick is not None:
                self.integrator.final_truth_row()
            self.truth.close()
        summary = self.summary()
        write_summary(self.out_dir, summary)
        if self.trace is not None:
            self.trace.write(self.out_dir)
        for ep in self.endpoints:
            ep.close()
        log.info("stopped (%s): mission %.3f s, min clearance %s, collided %s, rejected setpoints %d, "
                 "lockstep timeouts %d, real-time factor %.1f", self.exit_reason, summary["duration_s"],
                 summary["min_clearance_m"], summary["collided"], summary["rejected_setpoints"],
                 summary["lockstep_timeouts"], summary["realtime_factor"])
        return summary

    # ----------------------------------------------------------------------------------- one period
    def step_period(self) -> None:
        ap, tr = self.autopilot, self.trace
        if ap.mission_started:
            ap.update(self.clock.vehicle_time_s(), self.plant.on_ground)
        if tr is not None:
            tr.mark("checks")
            tr.period_start()
        self._emit_period()
        if tr is not None:
            tr.mark("emit")
        if self._held_back:  # what came after the last period's setpoint is this period's
            held, self._held_back = self._held_back, []
            for msg in held:
                self.commands.dispatch(msg)
            self._after_inbound()
            if tr is not None:
                tr.mark("held")
        self.pacer.wait(self._drain_endpoints, self._poll, lambda: self.stop_requested)
        if tr is not None:
            tr.mark("inbound")
        if self.stop_requested:
            return
        if ap.mission_start_pending:
            self._start_mission()
            self.clock.hold_period()  # the period in which OFFBOARD was entered stays frozen
        elif ap.mission_started:
            self._integrate_period()
        else:
            self.clock.hold_period()  # before mission start the initial state is held exactly
        if tr is not None:
            tr.mark("integrate")
        if self.duration_s is not None and self.clock.mission_start_tick is not None:
            if self.clock.mission_time_s() >= self.duration_s - 1e-9:
                self.request_stop("duration")

    def _start_mission(self) -> None:
        ap = self.autopilot
        ap.mission_start_pending = False
        ap.mission_started = True
        self.clock.mission_start_tick = self.clock.tick + self.clock.substeps
        self._wall_mission0 = self.wall()
        # Noise and gusts from mission start on are a function of the seed alone (the handshake's
        # length, which depends on the wall clock, must not shift them).
        self.sensors.reseed(self._seed_children[1])
        self.integrator.start_gusts()
        log.info("mission start: time_boot_ms %d", self.clock.time_boot_ms(self.clock.mission_start_tick))

    def _emit_period(self) -> None:
        self.pacer.expect(self.streams.emit_period())
        self._flush()

    def _integrate_period(self) -> None:
        self.integrator.integrate_period()

    # ----------------------------------------------------------------------------------- inbound
    def _dispatch(self, msg: Any) -> None:
        """In lockstep, once the awaited setpoint is in, what follows belongs to the next period (held back
        until it starts): a command sent just after a setpoint then always acts one period later, whether or
        not the two were read together (a lockstep flight does not depend on how reads were batched)."""
        if self.time_mode.lockstep and self.pacer.answered and self.pacer.awaiting_ms is not None:
            self._held_back.append(msg)
            return
        self.commands.dispatch(msg)

    def _poll(self, timeout_s: float) -> None:
        tr = self.trace
        if tr is not None:
            tr.mark("inbound")
        if transport.poll(self.endpoints, timeout_s, self._dispatch,
                          None if tr is None else lambda: tr.mark("select")):
            self._after_inbound()

    def _drain_endpoints(self) -> None:
        """Non-blocking: handle whatever is waiting on every endpoint."""
        if transport.drain(self.endpoints, self._dispatch):
            self._after_inbound()

    def _after_inbound(self) -> None:
        """Answers and notices out at once; a HEARTBEAT too when the mode or arming changed."""
        changed = self.autopilot.changed
        self.streams.drain_notices()
        if changed:
            self.streams.send_heartbeat()
        self._flush()

    def _flush(self) -> None:
        parts = self._batch.parts
        if not parts:
            return
        data = b"".join(parts)
        parts.clear()
        s = self.inject.silence_after_s
        if s is not None and self.wall() - self._wall0 >= s:
            return
        sm, m0 = self.inject.silence_after_mission_s, self._wall_mission0
        if sm is not None and m0 is not None and self.wall() - m0 >= sm:
            return
        for ep in self.endpoints:
            ep.write(data)

    # ----------------------------------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        ap, truth, plant, integ = self.autopilot, self.truth, self.plant, self.integrator
        started = self.clock.mission_start_tick is not None
        by_obs, min_c = {}, None
        if truth is not None and truth.rows > 0:
            by_obs = {oid: _finite_or_none(v) for oid, v in zip(truth.ids, truth.min_by_obstacle)}
            min_c = _finite_or_none(truth.min_clearance)
        collided = (min_c is not None and min_c < 0.0) or plant.ground_impacts > 0
        return {
            "min_clearance_m": min_c,
            "min_clearance_by_obstacle_m": by_obs,
            "collided": bool(collided),
            "duration_s": self.clock.mission_time_s() if started else 0.0,
            "mode_changes": ap.mode_changes,
            "failsafes": ap.failsafes,
            "rejected_setpoints": ap.rejected_setpoints,
            "lockstep_timeouts": self.pacer.timeouts,
            "seed": self.seed,
            "mission_start_time_boot_ms": self.clock.time_boot_ms(self.clock.mission_start_tick) if started else None,
            "realtime_factor": self._realtime_factor(),
            # beyond the contract's keys
            "accepted_setpoints": ap.accepted_setpoints,
            "bad_frames": self.commands.bad_frames,
            "rejected_v1": self.commands.rejected_v1,
            "ground_impacts": plant.ground_impacts,
            "max_ground_impact_speed_m_s": plant.max_impact_speed_m_s,
            "scenario": self.scenario.name,
            "time_mode": "lockstep" if self.time_mode.lockstep else "paced",
            "speedup": self.time_mode.speedup,
            "truth_rows": truth.rows if truth is not None else 0,
            "final_mode": ap.mode,
            "final_armed": ap.armed,
            "exit_reason": self.exit_reason,
            "dynamics": self.cfg.dynamics,
            "autopilot": self.cfg.autopilot.profile,
            "scheduling": dict(self.scheduling),
            **({"max_abs_lateral_m": integ.max_abs_lateral_m, "max_abs_roll_rad": integ.max_abs_roll_rad,
                "max_abs_heading_error_rad": integ.max_abs_heading_error_rad} if self.dynamics_3d else {}),
            # MAVLink 2 signing (security.*): inbound frames refused by class, all 0 without a key
            **self.commands.signing_counters(),
        }

    def _realtime_factor(self) -> float:
        """Vehicle time over wall time: of the mission once it started, else since open()."""
        wall_end = self._wall_end if self._wall_end is not None else self.wall()
        if self.clock.mission_start_tick is not None and self._wall_mission0 is not None:
            wall, sim = wall_end - self._wall_mission0, self.clock.mission_time_s()
        else:
            wall, sim = wall_end - self._wall0, self.clock.vehicle_time_s()
        return sim / wall if wall > 0 else 0.0


def _finite_or_none(v: float) -> float | None:
    return None if not math.isfinite(v) else v
