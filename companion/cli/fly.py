"""``companion fly --connect URL --scenario PATH --out DIR [--config config/companion.yaml]
[--controller-config config/controller.yaml] [--airframe config/airframes/NAME.yaml] [--no-cbf]``

Flies a scenario against a MAVLink vehicle (the bundled one, or a PX4 endpoint): waits for its heartbeat,
sets and checks the telemetry rates, streams setpoints, arms, switches to OFFBOARD, flies the mission's
reference with the EKF and the controller in the loop, then runs the end action. Writes DIR/steps.csv and
DIR/summary.json. SIGINT / SIGTERM end the session safely (hold, stop streaming) with exit 0.

Exit codes: 0 ok, 1 failure, 2 usage, 3 configuration, 4 no heartbeat, 5 refused (arm/mode),
6 telemetry missing, 7 watchdog abort, 8 the link's port could not be opened.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path

from companion.exit_codes import ExitCode

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_COMPANION_CONFIG = REPO_ROOT / "config" / "companion.yaml"


def _parser() -> argparse.ArgumentParser:
    from companion.config.controller import DEFAULT_CONTROLLER_CONFIG

    p = argparse.ArgumentParser(prog="companion fly", description=__doc__.split("\n\n")[1])
    p.add_argument("--connect", default=None, help="pymavlink connection string (default: link.connect of --config)")
    p.add_argument("--scenario", required=True, help="scenario YAML (config/scenarios/*.yaml)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--config", default=str(DEFAULT_COMPANION_CONFIG), help="companion YAML")
    p.add_argument("--controller-config", default=str(DEFAULT_CONTROLLER_CONFIG), help="controller YAML")
    p.add_argument("--airframe", default=None,
                   help="airframe YAML (config/airframes/*.yaml): replaces the controller's model; gains rescaled")
    p.add_argument("--no-cbf", action="store_true", help="baseline: the controller without its CBF rows")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    from companion.config.companion import load_companion_config
    from companion.config.controller import load_controller_config
    from companion.config.errors import ConfigError
    from companion.config.scenario import load_scenario
    from companion.control.controller import SequentialController
    from companion.runtime.flight import FlightRunner

    try:
        cfg = load_companion_config(args.config)
        ccfg = load_controller_config(args.controller_config, airframe=args.airframe)
        scenario = load_scenario(args.scenario)
    except ConfigError as exc:
        print(f"companion fly: configuration error: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)
    if abs(ccfg.rate_hz - cfg.rate_hz) > 1e-9:
        print(
            f"companion fly: configuration error: {args.config}: control.rate_hz = {cfg.rate_hz}: differs from "
            f"{args.controller_config}: control.rate_hz = {ccfg.rate_hz} (allowed: {ccfg.rate_hz:g}, the two must agree)",
            file=sys.stderr,
        )
        return int(ExitCode.CONFIG)
    try:
        ctrl = SequentialController(ccfg.model, ccfg, [o.barrier for o in scenario.obstacles], not args.no_cbf)
    except ValueError as exc:
        print(f"companion fly: configuration error: {exc}", file=sys.stderr)
        return int(ExitCode.CONFIG)

    stop = {"requested": False}

    def _on_signal(signum, frame):  # noqa: ARG001
        stop["requested"] = True

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner = FlightRunner(
            scenario, cfg, ctrl, ccfg.model, args.out, connect=args.connect, cbf_enabled=not args.no_cbf,
            stop_requested=lambda: stop["requested"],
        )
        result = runner.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    s = result.summary
    keys = ("scenario", "cbf", "steps", "min_clearance_m", "infeasible_steps", "fallback_steps", "final_error_m",
            "settle_time_s", "latency_us_median", "latency_us_p99", "late_steps")
    print(f"companion fly: {result.message} (exit {int(result.code)})")
    if s:
        print({k: s.get(k) for k in keys})
    return int(result.code)


if __name__ == "__main__":
    sys.exit(main())
