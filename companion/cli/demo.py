"""``companion demo``: the bundled vehicle and the companion, two processes on loopback, one scenario."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from companion.config import ConfigError, load_scenario
from companion.demo import DEFAULT_SCENARIO, DemoError, DemoOptions, run_demo
from companion.exit_codes import ExitCode


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion demo", description=__doc__)
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario file (default: (a))")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/demo-<scenario>)")
    p.add_argument("--realtime", action="store_true", help="fly in real time instead of lockstep")
    p.add_argument("--no-cbf", action="store_true", help="fly the baseline controller without the CBF rows")
    p.add_argument("--seed", type=int, default=1, help="vehicle noise seed (default 1)")
    p.add_argument("--port", type=int, default=None, help="loopback UDP port (default: a free one)")
    p.add_argument("--timeout", type=float, default=180.0, help="give up after this many seconds (default 180)")
    p.add_argument("--config", type=Path, default=None, help="companion configuration YAML")
    p.add_argument("--controller-config", type=Path, default=None, help="controller configuration YAML")
    p.add_argument("--vehicle-config", type=Path, default=None, help="bundled vehicle configuration YAML")
    p.add_argument("--tcp", action="store_true",
                   help="the vehicle serves TCP (tcpin, like ArduPilot SITL) and the companion connects to it")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


ROWS = [
    ("min clearance (truth)", "min_clearance_m", "m"),
    ("collided (truth)", "collided", ""),
    ("final error (truth)", "final_error_m", "m"),
    ("settle time, 5 cm (truth)", "settle_time_s", "s"),
    ("tracking error where safe (truth)", "tracking_error_where_safe_m", "m"),
    ("control steps", "steps", ""),
    ("infeasible steps", "infeasible_steps", ""),
    ("fallback steps", "fallback_steps", ""),
    ("max CBF residual", "max_cbf_residual", ""),
    ("thrust range", None, "N"),
    ("max |moment|", "max_abs_moment_nm", "N m"),
    ("controller step median / p99", None, "us"),
    ("lockstep timeouts (vehicle)", None, ""),
    ("rejected setpoints (vehicle)", None, ""),
    ("wall time", "wall_time_s", "s"),
]


def format_table(s: dict) -> str:
    lines = [f"scenario ({s.get('scenario')}), {'CBF' if s.get('cbf') else 'baseline, no CBF'}, {s.get('mode')}"]
    veh = s.get("vehicle", {})
    for label, key, unit in ROWS:
        if label == "thrust range":
            val = f"{_fmt(s.get('min_thrust_n'))} .. {_fmt(s.get('max_thrust_n'))}"
        elif label.startswith("controller step"):
            val = f"{_fmt(s.get('step_time_us_median'))} / {_fmt(s.get('step_time_us_p99'))}"
        elif label.startswith("lockstep timeouts"):
            val = _fmt(veh.get("lockstep_timeouts"))
        elif label.startswith("rejected setpoints"):
            val = _fmt(veh.get("rejected_setpoints"))
        else:
            if key not in s:
                continue
            val = _fmt(s.get(key))
        lines.append(f"  {label:<36} {val} {unit}".rstrip())
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"companion demo: {exc}", file=sys.stderr)
        return ExitCode.CONFIG
    out = args.out or Path("runs") / f"demo-{scenario.name}{'' if not args.no_cbf else '-nocbf'}"
    opts = DemoOptions(
        scenario_path=args.scenario,
        out_dir=out,
        realtime=args.realtime,
        cbf=not args.no_cbf,
        seed=args.seed,
        port=args.port,
        timeout_s=args.timeout,
        companion_config=args.config,
        controller_config=args.controller_config,
        vehicle_config=args.vehicle_config,
        transport="tcp" if args.tcp else "udp",
    )
    try:
        result = run_demo(opts, scenario)
    except DemoError as exc:
        print(f"companion demo: {exc}", file=sys.stderr)
        return ExitCode.PROCESS
    except KeyboardInterrupt:
        print("companion demo: interrupted; both processes stopped", file=sys.stderr)
        return ExitCode.FAILURE
    print(format_table(result.summary))
    print(f"  summary: {out / 'summary.json'}")
    for p in result.plots:
        print(f"  plot:    {p}")
    if opts.cbf and (result.summary.get("collided") or not result.summary.get("min_clearance_m", -1) > 0):
        print("companion demo: the vehicle's ground truth shows a collision with the CBF on", file=sys.stderr)
        return ExitCode.FAILURE
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
