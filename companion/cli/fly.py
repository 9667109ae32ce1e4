"""``companion fly [--connect URL] [--scenario PATH] [--out DIR] [--config config/companion.yaml]
[--controller-config config/controller.yaml] [--airframe config/airframes/NAME.yaml] [--no-cbf]``

Flies a scenario against a MAVLink vehicle (the bundled one, or a PX4 endpoint): waits for its heartbeat,
sets and checks the telemetry rates, streams setpoints, arms, switches to OFFBOARD, flies the mission's
reference with the EKF and the controller in the loop, then runs the end action. Writes DIR/steps.csv,
DIR/summary.json, DIR/console.log (what it logged) and DIR/companion.tlog (every MAVLink frame of the link, both
directions; --no-tlog: none). SIGINT / SIGTERM end the session safely (hold, stop streaming, logs written) with
exit 130 / 143.

Start-up prints one line per stage (link open and waiting for the vehicle's HEARTBEAT, heartbeat, parameters,
rates, arm/mode, mission start). ``--rt-priority N`` runs the control loop under SCHED_FIFO (see
companion/runtime/realtime.py); if the OS refuses, one line says so and the flight goes on.

Exit codes: 0 ok, 1 failure, 2 usage, 3 configuration, 4 no heartbeat, 5 refused (arm/mode),
6 telemetry missing, 7 watchdog abort, 8 the link's port could not be opened, 130 SIGINT, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from companion.cli.report import fmt_value, format_rows
from companion.exit_codes import ExitCode, help_epilog
from companion.resources import config_path

if TYPE_CHECKING:
    from companion.runtime.realtime import RealtimeRequest

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_COMPANION_CONFIG = config_path("companion.yaml")
DEFAULT_SCENARIO = config_path("scenarios/a.yaml")


EXIT_CODES = {
    ExitCode.OK: "ok: the mission completed and the end action ran",
    ExitCode.FAILURE: "failure: an unexpected error",
    ExitCode.USAGE: "usage: a bad command line",
    ExitCode.CONFIG: "configuration: a file, key or value is invalid (the message names it)",
    ExitCode.NO_HEARTBEAT: "the vehicle was never heard",
    ExitCode.REFUSED: "the vehicle refused arming or the mode change, or a required autopilot parameter is wrong",
    ExitCode.TELEMETRY: "telemetry missing or slower than the control rate",
    ExitCode.WATCHDOG: "a watchdog aborted the flight, after its safe stop",
    ExitCode.PROCESS: "the link cannot be opened: an unresolvable address, a refused connection, a taken port",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): the vehicle held, streaming stopped, logs written",
    ExitCode.TERMINATED: "SIGTERM: the same",
}


def _parser() -> argparse.ArgumentParser:
    from companion.config.controller import DEFAULT_CONTROLLER_CONFIG

    p = argparse.ArgumentParser(prog="companion fly", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--connect", default=None, help="pymavlink connection string (default: link.connect of --config)")
    # the defaults of sim-vehicle's: `sim-vehicle` and `companion fly` with no arguments fly (a) together
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO),
                   help="scenario YAML (config/scenarios/*.yaml; default: the shipped a.yaml, as sim-vehicle's)")
    p.add_argument("--out", default=None, help="output directory (default runs/fly-SCENARIO, e.g. runs/fly-a)")
    p.add_argument("--config", default=str(DEFAULT_COMPANION_CONFIG), help="companion YAML")
    p.add_argument("--controller-config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller YAML")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", dest="sets",
                   help="change one key of --config (validated like the file; repeatable), e.g. session.hover_s=5")
    p.add_argument("--set-controller", action="append", default=[], metavar="KEY.PATH=VALUE",
                   dest="controller_sets", help="change one key of --controller-config, e.g. cbf.gamma_b=2")
    p.add_argument("--airframe", default=None,
                   help="airframe YAML (config/airframes/*.yaml): replaces the controller's model; gains rescaled")
    p.add_argument("--no-cbf", action="store_true", help="baseline: the controller without its CBF rows")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the control loop under SCHED_FIFO at priority N (1..99; 0: normal scheduling); "
                        "overrides realtime.priority of --config. If the OS refuses, one line says so and the "
                        "flight goes on at normal priority")
    p.add_argument("--rt-cpu", type=int, default=None, metavar="CPU", help="pin the control loop to this CPU")
    p.add_argument("--rt-lock-memory", action="store_true", help="lock the process's memory (mlockall)")
    p.add_argument("--no-tlog", action="store_true", help="write no DIR/companion.tlog")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


CONSOLE_LOG = "console.log"  # in --out: what the run logged to stderr, also without a terminal


_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def _log_to_console_and_out(out: str, verbose: bool) -> logging.Handler | None:
    """Log to stderr and to OUT/console.log, in one format (logging's FileHandler writes each record at once).
    Returns the file's handler (main removes it at the end), None when OUT cannot be written."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format=_LOG_FORMAT, stream=sys.stderr)
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(Path(out) / CONSOLE_LOG, mode="w")
    except OSError as exc:
        print(f"companion fly: --out {out}: cannot write {CONSOLE_LOG} ({exc.strerror or exc}); logging to stderr "
              "only", file=sys.stderr)
        return None
    handler.setFormatter(logging.Formatter(_LOG_FORMAT))
    logging.getLogger().addHandler(handler)
    return handler


def _realtime_request(args, rc):
    """--rt-* over the configuration's realtime section; None (after a message) for a bad priority."""
    from companion.runtime.realtime import RealtimeRequest

    prio = rc.priority if args.rt_priority is None else args.rt_priority
    if not 0 <= prio <= 99:
        print(f"companion fly: --rt-priority {prio}: must be in [0, 99] (0: normal scheduling)", file=sys.stderr)
        return None
    return RealtimeRequest(prio, rc.cpu if args.rt_cpu is None else args.rt_cpu, rc.lock_memory or args.rt_lock_memory)


def main(argv: list[str] | None = None, *, transport=None) -> int:
    """``companion fly``. ``transport`` (a companion.mavlink.transport.DatagramTransport): the link's datagrams go
    through it instead of the ``--connect`` socket (the lab's in-process mode)."""
    args = _parser().parse_args(argv)
    if args.out is None:
        args.out = str(Path("runs") / f"fly-{Path(args.scenario).stem}")
    handler = _log_to_console_and_out(args.out, args.verbose)
    try:
        return _main(args, transport)
    finally:
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.close()


def _main(args: argparse.Namespace, transport=None) -> int:
    from companion.config.companion import load_companion_config
    from companion.config.controller import load_controller_config
    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario
    from companion.control.controller import SequentialController

    try:
        cfg = load_companion_config(args.config, sets=args.sets)
        ccfg = load_controller_config(args.controller_config, sets=args.controller_sets,
                                      airframe=args.airframe)
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"companion fly: configuration error: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)
    # One control-rate setting: fly runs at the companion file's control.rate_hz (requested from the vehicle
    # and checked against what it streams at start-up). The controller file's control.rate_hz is the rate of
    # the offline tools (companion simulate, bench), which have no vehicle; here it is replaced.
    if abs(ccfg.rate_hz - cfg.rate_hz) > 1e-9:
        logging.getLogger("companion.fly").info(
            "control rate %g Hz from %s (control.rate_hz); %s's control.rate_hz = %g is for companion simulate only",
            cfg.rate_hz, args.config, args.controller_config, ccfg.rate_hz)
    ccfg = dataclasses.replace(ccfg, rate_hz=cfg.rate_hz)
    # thrust kept for moment authority (the companion file's rate_loop.min_thrust_share: a property of how the
    # vehicle makes its moment, so it lives beside the rate-loop model, not in the shared controller file)
    if cfg.min_thrust_share != ccfg.position.min_thrust_share:
        ccfg = dataclasses.replace(ccfg, position=dataclasses.replace(ccfg.position,
                                                                      min_thrust_share=cfg.min_thrust_share))
    problem = _configs_disagree(args, cfg, ccfg, scenario)
    if problem:
        print(f"companion fly: configuration error: {problem}", file=sys.stderr)
        return int(ExitCode.CONFIG)
    try:
        ctrl = SequentialController(ccfg.model, ccfg, [o.barrier for o in scenario.obstacles], not args.no_cbf,
                                    ground_y_m=scenario.ground_y_m)
    except ValueError as exc:
        print(f"companion fly: configuration error: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)

    realtime = _realtime_request(args, cfg.realtime)
    if realtime is None:
        return int(ExitCode.USAGE)
    return _fly(args, scenario, cfg, ccfg, ctrl, realtime, transport)


def _configs_disagree(args: argparse.Namespace, cfg, ccfg, scenario) -> str | None:
    """What makes the three files unfit to fly together, or None: an obstacle's radius changes (flown only by ``companion simulate``), or the controller plans with more thrust than the
    companion's thrust map can ask for (one actuator envelope)."""
    varying = [(i, o) for i, o in enumerate(scenario.obstacles) if o.radius_varies]
    if varying:  # in flight each obstacle's radius is the scenario's constant radius_m
        i, o = varying[0]
        return (f"{args.scenario}: obstacles[{i}] (id {o.id!r}): "
                f"radius_rate_m_s = {o.radius_rate_m_s:g}, radius_accel_m_s2 = {o.radius_accel_m_s2:g}: a changing "
                f"radius is flown only by companion simulate (allowed here: 0 and 0)")
    deliverable_n = cfg.thrust_map.scale_n(ccfg.model.mass_kg, ccfg.model.gravity_m_s2)
    if ccfg.model.max_thrust_n > deliverable_n * (1.0 + 1e-12):
        src = args.airframe or args.controller_config
        tm = cfg.thrust_map
        how = (f"thrust_map.max_thrust_n = {tm.max_thrust_n:g}" if tm.kind == "max_thrust" else
               f"m g / c(hover_thrust = {tm.hover_thrust:g}) = {ccfg.model.mass_kg * ccfg.model.gravity_m_s2:g} N / "
               f"{ccfg.model.mass_kg * ccfg.model.gravity_m_s2 / deliverable_n:.4g}")
        return (f"{src}: model.max_thrust_n = {ccfg.model.max_thrust_n:g} N: above the "
                f"{deliverable_n:.4g} N that {args.config}'s thrust map can deliver at full command ({how}) "
                f"(allowed: (0, {deliverable_n:.4g}]; lower model.max_thrust_n or correct the thrust map)")
    return None


def _fly(args: argparse.Namespace, scenario, cfg, ccfg, ctrl, realtime: RealtimeRequest, transport=None) -> int:
    """The flight, with SIGINT / SIGTERM turned into a requested stop (a clean hold, logs written); the exit code."""
    from companion.runtime.flight import FlightRunner

    stop = {"requested": False, "signal": None}

    def _on_signal(signum, frame):  # noqa: ARG001
        stop["requested"] = True
        stop["signal"] = stop["signal"] or signum

    # signal handlers can only be set from the main thread (a flight in another thread, e.g. a Dask worker's
    # task, is stopped by its caller)
    on_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if on_main else {}
    try:
        runner = FlightRunner(
            scenario, cfg, ctrl, ccfg.model, args.out, connect=args.connect, cbf_enabled=not args.no_cbf,
            transport=transport,
            stop_requested=lambda: stop["requested"], realtime=realtime if realtime.any else None,
            defer_estimator=True,  # filterpy / scipy after the link is open and the wait announced
            tlog=not args.no_tlog,
        )
        result = runner.run()
    finally:
        # in-process callers (a lockstep worker flying many runs) get their handlers back. The companion process
        # has nothing left to stop once the flight has ended (hold done, logs written): a SIGINT / SIGTERM that
        # lands while it prints and shuts down is ignored, so that it exits with the flight's own code instead
        # of dying of the signal. SIG_IGN, not a Python handler: the interpreter's finalisation resets Python
        # handlers to SIG_DFL, but leaves an ignored signal ignored.
        for s, h in old.items():
            signal.signal(s, h if transport is not None else signal.SIG_IGN)
    s = result.summary
    code = int(result.code)
    if stop["signal"] is not None and code == ExitCode.OK:
        # stopped by SIGINT / SIGTERM after a clean hold, logs written: not a completed mission
        code = int(ExitCode.INTERRUPTED if stop["signal"] == signal.SIGINT else ExitCode.TERMINATED)
    if s:
        print(format_rows(f"scenario ({s.get('scenario')}), {'CBF' if s.get('cbf') else 'baseline, no CBF'}, "
                          f"{s.get('autopilot_profile') or 'vehicle'}", [
            ("control steps", s.get("steps"), ""),
            ("min clearance (estimate)", s.get("min_clearance_m"), "m"),
            ("final error (estimate)", s.get("final_error_m"), "m"),
            ("settle time, 5 cm (estimate)", s.get("settle_time_s"), "s"),
            ("infeasible steps", s.get("infeasible_steps"), ""),
            ("fallback steps", s.get("fallback_steps"), ""),
            ("position barrier steps", s.get("position_barrier_steps"), ""),
            ("latency median / p99", f"{fmt_value(s.get('latency_us_median'))} / "
                                     f"{fmt_value(s.get('latency_us_p99'))}", "us"),
            ("late steps", s.get("late_steps"), ""),
        ]))
        print(f"  summary: {Path(args.out) / 'summary.json'}")
    print(f"companion fly: {result.message} (exit {code})")
    return code


if __name__ == "__main__":
    sys.exit(main())
