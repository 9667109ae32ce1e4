"""``companion simulate --scenario PATH --out DIR [--no-cbf] [--controller-config config/controller.yaml]``

Flies a scenario in-process against the controller's own model (perfect information) and writes
DIR/steps.csv, DIR/summary.json and the plots in DIR/plots/; one line per stage on stderr. Exit codes: 0 the
run completed (its safety figures are in summary.json), 2 bad command line, 3 an invalid configuration or
scenario (message on stderr), 1 failure, 130 SIGINT.

The in-process simulator behind ``companion simulate``: the paper's experiment with perfect information.

The controller runs at ``config.rate_hz`` with a zero-order hold; the plant is the controller's own nominal
model integrated with RK4 at ``physics_rate_hz`` (an integer multiple of the control rate, ≥ 1 kHz). Moving
obstacles follow the scenario's analytic motion (centre, velocity, acceleration exact). Clearance, ĝ and ĥ
are evaluated on the physics grid, so that dips between control instants are seen.

The ground (``world.ground_y_m``) is modelled as the bundled vehicle models it (``sim_vehicle/physics.py``):
a hard floor checked after every physics step. Reaching it sets y to the ground, stops any downward and
sideways speed (no sliding) and counts a contact; a touchdown faster than the vehicle's default
``ground.impact_speed_m_s`` is a ground impact, which counts as a collision, as in the vehicle's summary.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config.scenario import Scenario
from companion.control.barrier import clearance_m
from companion.control.controller import SequentialController, StepResult
from companion.control.reference import obstacle_state_from_scenario, reference_from_scenario
from companion.control.settings import ControllerConfig
from companion.lab.metrics import settle_time_s
from companion.model.dynamics import rk4_step_tuple
from companion.lab.plots import RunTrace
import argparse
import sys
from companion.exit_codes import ExitCode, help_epilog

SETTLE_RADIUS_M = 0.05


class GroundContact:
    """The bundled vehicle's ground (``sim_vehicle.physics.Plant``): a hard floor at ``ground_y_m``.

    ``apply(x)`` after each physics step returns the state with the floor enforced: at or below it, y is the
    ground, vy < 0 and vx become 0; the first sample of each touchdown is a contact, and one faster than
    ``impact_speed_m_s`` (downward) an impact. ``ground_y_m`` None: no ground, the state is returned as is.
    """

    def __init__(self, ground_y_m: float | None, *, impact_speed_m_s: float, y_m: float) -> None:
        self.ground_y_m = ground_y_m
        self.impact_speed_m_s = impact_speed_m_s
        self.on_ground = ground_y_m is not None and y_m <= ground_y_m
        self.contacts = 0
        self.impacts = 0
        self.max_impact_speed_m_s = 0.0

    def apply(self, x: tuple) -> tuple:
        gy = self.ground_y_m
        if gy is None:
            return x
        if x[1] <= gy:
            if not self.on_ground:
                impact = -x[4] if x[4] < 0.0 else 0.0
                self.contacts += 1
                if impact > self.max_impact_speed_m_s:
                    self.max_impact_speed_m_s = impact
                if impact > self.impact_speed_m_s:
                    self.impacts += 1
            self.on_ground = True
            return (x[0], gy, x[2], 0.0, x[4] if x[4] > 0.0 else 0.0, x[5])
        self.on_ground = False
        return x


@dataclass
class SimulationResult:
    summary: dict[str, Any]
    trace: RunTrace
    step_rows: list[dict[str, Any]] = field(repr=False)
    step_columns: list[str] = field(repr=False)


def _substeps(physics_rate_hz: float, rate_hz: float) -> int:
    """Physics sub-steps per control period; the physics rate must be >= 1 kHz and a whole multiple of it."""
    ratio = physics_rate_hz / rate_hz
    substeps = int(round(ratio))
    if physics_rate_hz < 1000.0 or substeps < 1 or abs(ratio - substeps) > 1e-9:
        raise ValueError(f"physics_rate_hz = {physics_rate_hz}: must be >= 1000 and an integer multiple of the "
                         f"control rate {rate_hz} Hz")
    return substeps


def _step_columns(ids: list[str]) -> list[str]:
    return (["t_s", "x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s", "x_ref_m", "y_ref_m",
             "thrust_n", "moment_nm", "thrust_cmd_n", "theta_c_rad", "theta_rate_c_rad_s", "status", "fallback",
             "tilt_clipped", "clf_slack", "max_cbf_residual", "min_cbf_margin", "stall"]
            + [f"h_{i}" for i in ids] + [f"g_hat_{i}" for i in ids] + ["step_time_us"])


class _Grid:
    """The physics-rate record of a run: time, state, inputs, θ_c, and per obstacle its centre, the clearance
    and the barrier values (ĥ, ĝ) at every physics step."""

    def __init__(self, n_grid: int, obstacles_cfg, barriers) -> None:
        ids = [o.id for o in obstacles_cfg]
        self.obstacles_cfg, self.barriers = obstacles_cfg, barriers
        self.t = np.empty(n_grid)
        self.states = np.empty((n_grid, 6))
        self.thrust = np.empty(n_grid)
        self.moment = np.empty(n_grid)
        self.theta_c = np.empty(n_grid)
        self.centers = {i: np.empty((n_grid, 2)) for i in ids}
        self.clear = {i: np.empty(n_grid) for i in ids}
        self.h = {i: np.empty(n_grid) for i in ids}
        self.g = {i: np.empty(n_grid) for i in ids}

    def record(self, gi: int, t: float, xs: tuple, F: float, M: float, th_c: float) -> None:
        self.t[gi] = t
        self.states[gi] = xs
        self.thrust[gi] = F
        self.moment[gi] = M
        self.theta_c[gi] = th_c
        for o, bar in zip(self.obstacles_cfg, self.barriers):
            ob = obstacle_state_from_scenario(o, t)
            self.centers[o.id][gi] = ob.center_m
            self.clear[o.id][gi] = clearance_m(xs[0], xs[1], ob)
            bt = bar.terms(xs, ob)
            self.h[o.id][gi] = bt.h
            self.g[o.id][gi] = bt.g_hat


def run_scenario(
    scenario: Scenario,
    config: ControllerConfig,
    *,
    cbf_enabled: bool = True,
    backend: str | None = None,
    physics_rate_hz: float = 1000.0,
    on_start=None,
) -> SimulationResult:
    """Fly ``scenario`` in-process; returns the summary (the controller-core issue's keys plus extras).
    ``on_start(n_steps)``, if given, hears once the start has been checked, before the first step."""
    rate_hz = config.rate_hz
    substeps = _substeps(physics_rate_hz, rate_hz)
    model = config.model
    obstacles_cfg = scenario.obstacles
    ids = [o.id for o in obstacles_cfg]
    ctrl = SequentialController(model, config, [o.barrier for o in obstacles_cfg], cbf_enabled, backend=backend,
                                ground_y_m=scenario.ground_y_m)
    ref = reference_from_scenario(scenario.reference)
    dt = 1.0 / rate_hz
    n_steps = int(math.floor(scenario.duration_s * rate_hz + 1e-9))
    x = scenario.initial_state.as_tuple()
    from sim_vehicle.config import VehicleConfig

    ground = GroundContact(scenario.ground_y_m, impact_speed_m_s=VehicleConfig().ground_impact_speed_m_s,
                           y_m=x[1])
    ctrl.check_start(0.0, x, [obstacle_state_from_scenario(o, 0.0) for o in obstacles_cfg])
    if on_start is not None:
        on_start(n_steps)

    grid = _Grid(n_steps * substeps + 1, obstacles_cfg, ctrl.barriers)
    columns = _step_columns(ids)
    rows, step_times_us, max_dm = _fly(ctrl, ref, ground, grid, columns, x, obstacles_cfg, model,
                                       n_steps=n_steps, substeps=substeps, dt=dt)
    summary = _summary(scenario, config, ctrl, ref, ground, grid, rows, step_times_us,
                       cbf_enabled=cbf_enabled, n_steps=n_steps, physics_rate_hz=physics_rate_hz, max_dm=max_dm)
    trace = RunTrace(
        t_s=grid.t, state=grid.states, thrust_n=grid.thrust, moment_nm=grid.moment, obstacle_centers_m=grid.centers,
        h=grid.h, theta_c_rad=grid.theta_c,
    )
    return SimulationResult(summary, trace, rows, columns)


def _fly(ctrl: SequentialController, ref, ground: GroundContact, grid: _Grid, columns: list[str], x: tuple,
         obstacles_cfg, model, *, n_steps: int, substeps: int, dt: float) -> tuple[list[dict[str, Any]], list[float], float]:
    """The control loop: ``n_steps`` controller steps from state ``x``, each input held over ``substeps`` RK4
    steps of the plant (with ground contact), every physics step recorded in ``grid``. Returns (the per-step
    rows, the step times in µs, the largest change of M between steps)."""
    h_dt = dt / substeps
    n_grid = len(grid.t)
    step_times_us: list[float] = []
    rows: list[dict[str, Any]] = []
    max_dm = 0.0
    prev_m: float | None = None
    res: StepResult | None = None
    gi = 0
    for k in range(n_steps):
        t = k * dt
        obs = [obstacle_state_from_scenario(o, t) for o in obstacles_cfg]
        rs = ref.sample(t)
        t0 = time.perf_counter_ns()
        res = ctrl.step(t, x, rs, obs)
        step_us = (time.perf_counter_ns() - t0) / 1000.0
        step_times_us.append(step_us)
        F, M = res.thrust_n, res.moment_nm
        if prev_m is not None:
            max_dm = max(max_dm, abs(M - prev_m))
        prev_m = M
        rows.append(dict(zip(columns, [
            t, *x, rs.position_m[0], rs.position_m[1], F, M, res.thrust_cmd_n, res.theta_c_rad,
            res.theta_rate_c_rad_s, res.status.value, int(res.fallback), int(res.tilt_clipped), res.clf_slack,
            res.max_cbf_residual, res.min_cbf_margin, res.stall, *res.h, *res.g_hat, step_us,
        ])))
        grid.record(gi, t, x, F, M, res.theta_c_rad)
        for j in range(substeps):
            x = ground.apply(rk4_step_tuple(x, F, M, h_dt, model))
            gi += 1
            if j < substeps - 1 or k == n_steps - 1:
                grid.record(gi, t + (j + 1) * h_dt, x, F, M, res.theta_c_rad)
        if not all(math.isfinite(v) for v in x):
            raise FloatingPointError(f"state became non-finite at t = {t:.3f} s: {x}")
    gi_end = gi + 1
    assert gi_end == n_grid

    return rows, step_times_us, max_dm


def _summary(scenario: Scenario, config: ControllerConfig, ctrl: SequentialController, ref, ground: GroundContact,
             grid: _Grid, rows: list[dict[str, Any]], step_times_us: list[float], *, cbf_enabled: bool, n_steps: int,
             physics_rate_hz: float, max_dm: float) -> dict[str, Any]:
    """The run's summary (the controller-core issue's keys, then extras) from the model-rate record."""
    model = config.model
    ids = list(grid.clear)
    n_grid = len(grid.t)
    t_grid, states, thrust, moment, clear = grid.t, grid.states, grid.thrust, grid.moment, grid.clear
    ref_xy = np.array([ref.sample(t).position_m for t in t_grid])
    err = np.hypot(states[:, 0] - ref_xy[:, 0], states[:, 1] - ref_xy[:, 1])
    clear_min = np.min(np.vstack([clear[i] for i in ids]), axis=0) if ids else np.full(n_grid, np.inf)
    c = ctrl.counts
    st_sorted = sorted(step_times_us)
    return {
        "scenario": scenario.name,
        "cbf": bool(cbf_enabled),
        "steps": n_steps,
        "min_clearance_m": float(np.min(clear_min)) if ids else None,
        "collided": bool(np.min(clear_min) < 0.0) or ground.impacts > 0 if ids else ground.impacts > 0,
        "infeasible_steps": c["infeasible"],
        "fallback_steps": c["fallback"],
        "max_cbf_residual": max((r["max_cbf_residual"] for r in rows), default=0.0),
        "final_error_m": float(err[-1]),
        "settle_time_s": settle_time_s(t_grid, err, SETTLE_RADIUS_M) if getattr(ref, "is_setpoint", False) else None,
        "min_thrust_n": float(np.min(thrust)),
        "max_thrust_n": float(np.max(thrust)),
        "max_abs_moment_nm": float(np.max(np.abs(moment))),
        "step_time_us_median": float(np.median(step_times_us)),
        "step_time_us_p99": float(st_sorted[min(len(st_sorted) - 1, int(math.ceil(0.99 * len(st_sorted))) - 1)]),
        # extras
        "unverified_steps": c["unverified"],
        "solved_steps": c["solved"],
        "tilt_clipped_steps": c["tilt_clipped"],
        "position_barrier_steps": c["position_barrier"],  # steps the position level's barrier changed f (math.md)
        "stall_events": ctrl.escape.stall_events,  # stalls of the position level detected (control.escape)
        "stall_steps": ctrl.escape.stall_steps,  # steps spent in them (escaping, with escape.enabled)
        "backend": ctrl.backend_name,
        "control_rate_hz": config.rate_hz,
        "physics_rate_hz": float(physics_rate_hz),
        "duration_s": float(t_grid[-1]),
        "min_clearance_by_obstacle_m": {i: float(np.min(clear[i])) for i in ids},
        "min_h_by_obstacle": {i: float(np.min(grid.h[i])) for i in ids},
        "min_g_hat_by_obstacle": {i: float(np.min(grid.g[i])) for i in ids},
        "clearance_source": "model",
        "scenario_file": scenario.source,
        "controller_config": config.source,
        "theta_rate_c_source": config.orientation.theta_rate_c_source,
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "max_abs_moment_change_nm": float(max_dm),
        "limits": {"max_thrust_n": model.max_thrust_n, "max_moment_nm": model.max_moment_nm},
        "step_time_us_max": float(st_sorted[-1]),
        "ground_y_m": scenario.ground_y_m,
        "ground_contacts": ground.contacts,
        "ground_impacts": ground.impacts,
        "max_ground_impact_speed_m_s": ground.max_impact_speed_m_s,
    }


def write_outputs(result: SimulationResult, scenario: Scenario, out_dir: str | Path, *, plots: bool = True) -> list[Path]:
    """DIR/steps.csv, DIR/summary.json and (optionally) the plots in DIR/plots/. Returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    csv_path = out / "steps.csv"
    with csv_path.open("w") as fh:
        fh.write(",".join(result.step_columns) + "\n")
        for r in result.step_rows:
            fh.write(",".join(_fmt(r[c]) for c in result.step_columns) + "\n")
    written.append(csv_path)
    sp = out / "summary.json"
    sp.write_text(json.dumps(result.summary, indent=2, sort_keys=False) + "\n")
    written.append(sp)
    if plots:
        from companion.lab.plots import plot_run

        lim = result.summary["limits"]
        title = f"scenario {scenario.name} ({'CBF' if result.summary['cbf'] else 'no CBF'})"
        written += plot_run(scenario, result.trace, out / "plots", max_thrust_n=lim["max_thrust_n"],
                            max_moment_nm=lim["max_moment_nm"], title=title)
    return written


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


# ---- command line

EXIT_CODES = {
    ExitCode.OK: "the run completed (its safety figures are in OUT/summary.json)",
    ExitCode.FAILURE: "failure: an unexpected error",
    ExitCode.USAGE: "usage: a bad command line",
    ExitCode.CONFIG: "configuration: a file, key or value is invalid, or the start is unsafe (the message names it)",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): stopped, nothing written",
}


def _parser() -> argparse.ArgumentParser:
    from companion.config.controller import DEFAULT_CONTROLLER_CONFIG

    p = argparse.ArgumentParser(prog="companion simulate", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--scenario", required=True, help="scenario YAML (config/scenarios/*.yaml)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-cbf", action="store_true", help="baseline: the same two levels without the CBF rows")
    # the names of companion fly and demo: --config is the companion file there, which simulate does not read
    p.add_argument("--controller-config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller YAML")
    p.add_argument("--set-controller", action="append", default=[], metavar="KEY.PATH=VALUE", dest="controller_sets",
                   help="change one key of --controller-config (validated like the file; repeatable), e.g. "
                        "cbf.gamma_b=2")
    p.add_argument("--config", default=None, dest="old_config", help=argparse.SUPPRESS)
    p.add_argument("--set", action="append", default=[], dest="old_sets", help=argparse.SUPPRESS)
    p.add_argument("--backend", choices=("daqp", "osqp"), default=None, help="override qp.backend")
    p.add_argument("--physics-rate-hz", type=float, default=1000.0, help="RK4 rate (>= 1000, multiple of the control rate)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    return p


def _progress(msg: str) -> None:
    """One line per stage on stderr (stdout keeps the table)."""
    print(f"companion simulate: {msg}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.old_config is not None or args.old_sets:
        opt = "--config" if args.old_config is not None else "--set"
        print(f"companion simulate: {opt} is the companion file's option (companion fly, companion demo); simulate "
              f"reads the controller file: use --controller-config PATH and --set-controller KEY.PATH=VALUE",
              file=sys.stderr)
        return int(ExitCode.USAGE)
    from companion.config.controller import load_controller_config
    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario
    from companion.control.controller import StartupError

    try:
        config = load_controller_config(args.controller_config, sets=args.controller_sets)
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"companion simulate: configuration error: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)
    def started(n_steps: int) -> None:  # after the start check: a refused start is one line on stderr
        _progress(f"flying scenario ({scenario.name}) in process: {scenario.duration_s:g} s of mission, {n_steps} "
                  f"control steps at {config.rate_hz:g} Hz, physics at {args.physics_rate_hz:g} Hz")

    t0 = time.monotonic()
    try:
        result = run_scenario(scenario, config, cbf_enabled=not args.no_cbf, backend=args.backend,
                              physics_rate_hz=args.physics_rate_hz, on_start=started)
    except StartupError as exc:
        print(f"companion simulate: cannot start {args.scenario}: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)
    except ValueError as exc:
        print(f"companion simulate: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    _progress(f"flown in {time.monotonic() - t0:.1f} s; writing steps.csv, summary.json"
              + ("" if args.no_plots else " and the plots") + f" into {args.out}")
    written = write_outputs(result, scenario, args.out, plots=not args.no_plots)
    s = result.summary
    from companion.cli.report import fmt_value, format_rows

    print(format_rows(f"scenario ({s['scenario']}), {'CBF' if s['cbf'] else 'baseline, no CBF'}, simulated "
                      "(exact state, in process)", [
        ("min clearance", s["min_clearance_m"], "m"),
        ("collided", s["collided"], ""),
        ("final error", s["final_error_m"], "m"),
        ("settle time, 5 cm", s["settle_time_s"], "s"),
        ("control steps", s["steps"], ""),
        ("infeasible steps", s["infeasible_steps"], ""),
        ("fallback steps", s["fallback_steps"], ""),
        ("max CBF residual", s["max_cbf_residual"], ""),
        ("controller step median / p99",
         f"{fmt_value(s['step_time_us_median'])} / {fmt_value(s['step_time_us_p99'])}", "us"),
    ]))
    print(f"  summary: {Path(args.out) / 'summary.json'}")
    for f in written:
        if f.suffix == ".png":
            print(f"  plot:    {f}")
    return int(ExitCode.OK)


if __name__ == "__main__":
    sys.exit(main())
