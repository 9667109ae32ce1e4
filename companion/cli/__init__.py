"""``companion`` command line: one subcommand per module in this package.

Every subcommand is ``main(argv) -> int`` so tests can call it directly.
"""

from __future__ import annotations

import importlib
import sys

SUBCOMMANDS = {
    "simulate": ("companion.lab.simulate", "fly a scenario in-process against the controller's own model"),
    "fly": ("companion.cli.fly", "fly a scenario against a MAVLink vehicle (bundled, PX4 or ArduPilot)"),
    "demo": ("companion.lab.demo", "start the bundled vehicle and the companion on loopback and fly a scenario"),
    "bench": ("companion.lab.bench", "measure speed: controller, QP backends, EKF, loopback latency"),
    "impair": ("companion.lab.impair", "fly the demo through a lossy/delayed/blacked-out link, restart mid-flight"),
    "campaign": ("companion.lab.campaign", "fly N randomised runs under model mismatch and noise (Monte Carlo)"),
    "fuzz": ("companion.lab.fuzz", "throw seeded bad MAVLink at the vehicle or the companion over its socket"),
}


def _usage() -> str:
    lines = ["usage: companion <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    lines += ["", "companion <command> --help shows a command's options and its exit codes; companion --version the "
              "installed version.", "",
              "exit codes (each command's --help lists the ones it uses): 0 ok, 1 failure, 2 usage, 3 configuration,",
              "4 vehicle never heard, 5 refused, 6 telemetry, 7 watchdog abort, 8 link or child process,",
              "130 SIGINT (Ctrl-C), 143 SIGTERM"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        from companion import DISTRIBUTION, __version__

        print(f"companion {__version__} ({DISTRIBUTION}, Python {sys.version.split()[0]})")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"companion: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    try:
        return int(module.main(rest))
    except KeyboardInterrupt:
        # a command without a SIGINT handler of its own (fly and demo hold the vehicle first and return 130
        # themselves): Ctrl-C ends it with 130 and one line, not a traceback and 1
        from companion.exit_codes import ExitCode

        print(f"companion {name}: interrupted (SIGINT)", file=sys.stderr)
        return int(ExitCode.INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
