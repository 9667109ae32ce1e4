"""``sim-vehicle``: the bundled software vehicle on a MAVLink link.

    sim-vehicle --scenario PATH --connect URL [--realtime | --speedup N | --lockstep [--speedup N]]
                --out DIR [--seed N] [--duration S] [--config PATH] [--gcs URL] [--no-tlog]
                [--dynamics planar|3d] [--autopilot px4|ardupilot] [--inject KEY[=VALUE] ...]
                [--rt-priority N]

``--rt-priority N`` runs the vehicle under SCHED_FIFO at priority N (1..99), as an autopilot with a CPU of its
own (sim_vehicle/realtime.py); when the OS refuses, one line says so and it runs at normal priority.

``--connect tcpin:127.0.0.1:5760`` serves TCP like ArduPilot SITL (one client at a time).

MAVLink 2 signing comes from the ``security`` section of the ``--config`` file (key file, require, link id).

Exit codes: 0 ok, 1 failure, 2 usage, 3 configuration, 8 a link could not be opened (a port taken; the
companion's code for it).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import threading
import sys
from pathlib import Path

from sim_vehicle.resources import config_path
from sim_vehicle.config import DYNAMICS, PROFILES, load_scenario_world, load_vehicle_config, with_overrides
from sim_vehicle.errors import VehicleConfigError
from sim_vehicle.realtime import apply_rt_priority, freeze_heap, rt_priority_arg
from sim_vehicle.server import Injections, TimeMode, VehicleServer

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_CONFIG = 0, 1, 2, 3
EXIT_LINK = 8  # --connect or a --gcs endpoint cannot be opened (port taken): companion's ExitCode.PROCESS

INJECT_KEYS = {
    "refuse_arm": "deny every arming command",
    "refuse_mode": "deny switching to OFFBOARD",
    "mute_position": "send no LOCAL_POSITION_NED for the vehicle",
    "mute_attitude": "send no ATTITUDE / ATTITUDE_QUATERNION",
    "silence_after_s": "=S: send nothing at all after S seconds of wall time",
    "silence_after_mission_s": "=S: send nothing at all after S seconds of wall time from mission start",
}


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def parse_injections(items: list[str]) -> Injections:
    """``--inject KEY[=VALUE]`` → Injections; ValueError names the bad item and the allowed keys."""
    kw: dict[str, object] = {}
    for item in items:
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in INJECT_KEYS:
            raise ValueError(f"--inject {item!r}: unknown fault (allowed: {', '.join(INJECT_KEYS)})")
        if key in ("silence_after_s", "silence_after_mission_s"):
            try:
                s = float(value)
            except ValueError:
                raise ValueError(f"--inject {item!r}: {key} needs a number of seconds >= 0") from None
            if not math.isfinite(s) or s < 0:
                raise ValueError(f"--inject {item!r}: {key} needs a number of seconds >= 0")
            kw[key] = s
        else:
            if value not in ("", "1", "true", "yes"):
                raise ValueError(f"--inject {item!r}: {key} takes no value")
            kw[key] = True
    return Injections(**kw)  # type: ignore[arg-type]


def _version() -> str:
    from sim_vehicle import DISTRIBUTION, __version__

    return f"sim-vehicle {__version__} ({DISTRIBUTION}, Python {sys.version.split()[0]})"


PRE_MISSION_GRACE_S = 60.0  # --duration S: no mission within S + this (wall): stop, never run for ever


def _bound_pre_mission(server: VehicleServer, duration_s: float, grace_s: float = PRE_MISSION_GRACE_S) -> threading.Timer:
    """A daemon timer that stops the server if its mission has not started within duration_s + grace_s."""
    limit_s = duration_s + grace_s

    def _expire() -> None:
        if server.mission_start_tick is None:
            logging.getLogger("sim_vehicle").warning("no mission started within %.0f s (--duration %g + %g s): "
                                                     "stopping", limit_s, duration_s, grace_s)
            server.request_stop("no mission within --duration")

    timer = threading.Timer(limit_s, _expire)
    timer.daemon = True
    timer.start()
    return timer


DEFAULT_CONNECT = "udpout:127.0.0.1:14540"

EXIT_CODES_HELP = """exit codes:
    0  ok: stopped at --duration, or by SIGINT / SIGTERM (its normal end: the truth log and summary written)
    1  failure: an unexpected error
    2  usage: a bad command line
    3  configuration: a vehicle or scenario file, key or value is invalid (the message names it)
    8  a link cannot be opened (a port taken; companion's code for it)"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-vehicle",
        description="The bundled software vehicle: a PX4-like autopilot, airframe and world over MAVLink.",
        epilog="faults for --inject:\n" + "\n".join(f"  {k}: {v}" for k, v in INJECT_KEYS.items())
        + "\n\n" + EXIT_CODES_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("-V", "--version", action="version", version=_version())
    # the defaults meet `companion fly`'s: its link is udpin:127.0.0.1:14540 (PX4 SITL's onboard link) and
    # `companion demo` flies seed 1
    p.add_argument("--scenario", default=None, help="scenario YAML (default: the shipped config/scenarios/a.yaml)")
    p.add_argument("--connect", default=DEFAULT_CONNECT,
                   help=f"pymavlink connection string (default {DEFAULT_CONNECT}: where companion fly listens)")
    p.add_argument("--out", default="runs/sim-vehicle",
                   help="directory for truth.csv, truth_summary.json, console.log and vehicle.tlog (default runs/sim-vehicle)")
    p.add_argument("--gcs", action="append", default=[], help="a further endpoint for a ground station")
    p.add_argument("--realtime", action="store_true", help="pace to the wall clock (the default)")
    p.add_argument("--speedup", type=_positive_float, default=None, help="pace at N times real time")
    p.add_argument("--lockstep", action="store_true",
                   help="advance a period only when its setpoint arrived (paced at --speedup when no stream)")
    p.add_argument("--seed", type=int, default=1, help="seed of the sensor noise and gusts (default 1, as companion demo)")
    p.add_argument("--duration", type=_positive_float, default=None,
                   help="stop after S seconds of vehicle time from mission start; also stop when no mission has "
                        f"started within S + {PRE_MISSION_GRACE_S:g} s of wall time (a client that never came)")
    p.add_argument("--config", default=None, help="vehicle YAML (default: built-in, = config/vehicle.yaml); its security section sets "
                        "MAVLink 2 signing")
    p.add_argument("--dynamics", choices=DYNAMICS, default=None,
                   help="planar (the paper's vehicle) or 3d (6-DOF); overrides vehicle.dynamics of --config")
    p.add_argument("--autopilot", choices=PROFILES, default=None,
                   help="present the vehicle as PX4 or ArduCopter; overrides autopilot.profile of --config")
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", dest="sets",
                   help="change one key of --config (or of the defaults; validated like the file; repeatable), "
                        "e.g. mismatch.mass_scale=1.2")
    p.add_argument("--inject", action="append", default=[], metavar="KEY[=VALUE]", help="fault injection")
    p.add_argument("--no-tlog", action="store_true",
                   help="write no OUT/vehicle.tlog (every MAVLink frame of --connect, both ways; vehicle-gcsN.tlog "
                        "for each --gcs)")
    p.add_argument("--rt-priority", type=rt_priority_arg, default=None, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99), as an autopilot with its own CPU; when the OS "
                        "refuses, one line says so and the vehicle runs at normal priority")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


CONSOLE_LOG = "console.log"  # in --out: what the vehicle logged to stderr


def _log_to_console_and_out(out: str, level: str) -> logging.Handler | None:
    """Log to stderr and to OUT/console.log in one format; the file's handler, None when OUT cannot be written."""
    fmt = "%(asctime)s sim-vehicle %(levelname)s %(message)s"
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr, format=fmt)
    try:
        Path(out).mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(Path(out) / CONSOLE_LOG, mode="w")
    except OSError as exc:
        print(f"sim-vehicle: --out {out}: cannot write {CONSOLE_LOG} ({exc.strerror or exc}); logging to stderr only",
              file=sys.stderr)
        return None
    handler.setFormatter(logging.Formatter(fmt))
    logging.getLogger().addHandler(handler)
    return handler


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage
        return int(exc.code or 0)
    if args.realtime and (args.speedup is not None or args.lockstep):
        print("sim-vehicle: --realtime cannot be combined with --speedup or --lockstep", file=sys.stderr)
        return EXIT_USAGE
    try:
        inject = parse_injections(args.inject)
    except ValueError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return EXIT_USAGE
    handler = _log_to_console_and_out(args.out, args.log_level)
    try:
        return _run(args, inject)
    finally:
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.close()


def _run(args: argparse.Namespace, inject: Injections) -> int:
    try:
        cfg = with_overrides(load_vehicle_config(args.config, sets=args.sets), dynamics=args.dynamics, profile=args.autopilot)
        scenario = load_scenario_world(args.scenario if args.scenario is not None else config_path("scenarios/a.yaml"))
    except VehicleConfigError as exc:
        print(f"sim-vehicle: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    time_mode = TimeMode(lockstep=args.lockstep, speedup=args.speedup or 1.0)
    # before any thread is started (the pre-mission timer): threads inherit the policy
    scheduling = (apply_rt_priority(args.rt_priority, "sim-vehicle", logging.getLogger("sim_vehicle"))
                  if args.rt_priority is not None else None)
    server = VehicleServer(cfg, scenario, [args.connect, *args.gcs], Path(args.out), seed=args.seed,
                           time_mode=time_mode, duration_s=args.duration, inject=inject, tlog=not args.no_tlog)
    if scheduling is not None:
        server.scheduling = scheduling

    def _on_signal(signum: int, _frame: object) -> None:
        server.request_stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.open()
    except OSError as exc:  # nothing flew: one line, no truth summary
        for ep in getattr(server, "endpoints", []):
            ep.close()
        for s, h in old.items():
            signal.signal(s, h)
        print(f"sim-vehicle: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_LINK
    code = EXIT_OK
    summary = None
    try:
        timer = _bound_pre_mission(server, args.duration) if args.duration is not None else None
        freeze_heap()
        server.run()
        if timer is not None:
            timer.cancel()
    except Exception:
        logging.getLogger("sim_vehicle").exception("vehicle failed")
        server.request_stop("error")
        code = EXIT_FAILURE
    finally:
        try:
            summary = server.close()
            write_summary_json(Path(args.out), summary)
        except Exception:
            logging.getLogger("sim_vehicle").exception("could not write the truth summary")
            code = EXIT_FAILURE
        for s, h in old.items():
            signal.signal(s, h)
    if summary is not None:
        try:
            print(format_table(summary))
            print(f"  summary: {Path(args.out) / SUMMARY_JSON}", flush=True)
        except (OSError, ValueError):  # stdout closed (a pipe whose reader died with the terminal's Ctrl-C)
            pass
    return code


SUMMARY_JSON = "summary.json"  # in --out: the record every command writes (= truth_summary.json, the old name)


def write_summary_json(out: Path, summary: dict) -> Path:
    """OUT/summary.json: the same record as OUT/truth_summary.json, under the name every command's record has."""
    path = out / SUMMARY_JSON
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
    tmp.replace(path)
    return path


def _fmt(v: object) -> str:
    """As companion's tables: 4 significant digits, yes/no, '-' for missing (None, NaN)."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


TABLE_ROWS = [  # (label, key of the truth summary, unit): the figures a reader looks at first
    ("min clearance (truth)", "min_clearance_m", "m"),
    ("collided (truth)", "collided", ""),
    ("mission time", "duration_s", "s"),
    ("accepted setpoints", "accepted_setpoints", ""),
    ("rejected setpoints", "rejected_setpoints", ""),
    ("bad frames", "bad_frames", ""),
    ("failsafes", "failsafes", ""),
    ("lockstep timeouts", "lockstep_timeouts", ""),
    ("final mode", "final_mode", ""),
    ("real-time factor", "realtime_factor", ""),
]


def format_table(summary: dict) -> str:
    """The short human table on stdout (companion's layout: companion/cli/report.py); the record is summary.json."""
    lines = [f"sim-vehicle, scenario ({summary.get('scenario')}), {summary.get('autopilot')}, "
             f"{summary.get('time_mode')}: stopped ({summary.get('exit_reason')})"]
    for label, key, unit in TABLE_ROWS:
        val = _fmt(summary.get(key))
        lines.append(f"  {label:<36} {val} {unit if val != '-' else ''}".rstrip())
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
