"""Distinct process exit codes shared by every companion CLI command."""

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    FAILURE = 1  # unexpected error, or the run's own checks failed
    USAGE = 2  # bad command line (argparse's own code)
    CONFIG = 3  # a configuration or scenario file is invalid
    NO_HEARTBEAT = 4  # the vehicle was never heard within the timeout
    REFUSED = 5  # the vehicle refused arming or a mode change
    TELEMETRY = 6  # required telemetry streams missing or stale
    WATCHDOG = 7  # a watchdog aborted the flight (divergence, infeasibility, stale data)
    PROCESS = 8  # a child process died or hung, or a port was taken (demo)
    INTERRUPTED = 130  # SIGINT (Ctrl-C), 128 + 2: stopped after a clean hold, logs written
    TERMINATED = 143  # SIGTERM, 128 + 15: the same


def help_epilog(meanings: dict[int, str]) -> str:
    """An argparse epilog (for RawDescriptionHelpFormatter): 'exit codes:' and one line per code."""
    return "exit codes:\n" + "\n".join(f"  {int(k):>3}  {v}" for k, v in sorted(meanings.items()))
