"""``--rt-priority N`` of ``sim-vehicle`` and of the relay: run this process under ``SCHED_FIFO`` at priority N.

Why the vehicle has it: the bundled vehicle stands in for an autopilot, and an autopilot has a CPU of its
own (a flight controller board) or, in PX4 SITL, runs its modules at real-time priority. On a shared,
loaded test machine a normal-priority vehicle is starved by whatever else runs there, stops sending
telemetry and pacing its physics, and a measurement of the companion under CPU load then measures the
vehicle's stalls instead (docs/realtime.md). Under ``SCHED_FIFO`` it runs ahead of every normal-priority
process, as an autopilot on its own CPU would. The vehicle's real-time loop sleeps in ``select`` until each
period's deadline, so it never holds a CPU it does not use; Linux also keeps 5 % of each second for normal
tasks (``/proc/sys/kernel/sched_rt_runtime_us``). The relay stands in for the network between the two (a
kernel path, which no user process can starve); it gets the option for the same reason.

The vehicle's own code: it never imports ``companion``. When the OS refuses (not root, no CAP_SYS_NICE,
RLIMIT_RTPRIO below N) one line on stderr says so and the process runs on at normal priority.
"""

from __future__ import annotations

import gc
import logging
import os

PRIORITY_MIN, PRIORITY_MAX = 1, 99


def apply_rt_priority(priority: int, who: str, logger: logging.Logger) -> dict:
    """``SCHED_FIFO`` at ``priority`` for this process's calling thread (threads started later inherit it).
    Never raises: returns ``{"policy", "priority", "refused"}`` (``refused`` None or the OS's reason)."""
    if not PRIORITY_MIN <= priority <= PRIORITY_MAX:
        raise ValueError(f"{who}: --rt-priority {priority}: must be in [{PRIORITY_MIN}, {PRIORITY_MAX}]")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        logger.warning("%s: real time refused: SCHED_FIFO priority %d: %s (needs root or CAP_SYS_NICE, or "
                       "RLIMIT_RTPRIO >= %d); running at normal priority", who, priority, why, priority)
        return {"policy": "normal", "priority": 0, "refused": why}
    logger.info("%s: running under SCHED_FIFO priority %d", who, priority)
    return {"policy": "SCHED_FIFO", "priority": priority, "refused": None}


def rt_priority_arg(text: str) -> int:
    """argparse type of ``--rt-priority``: an integer in [1, 99]."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not PRIORITY_MIN <= v <= PRIORITY_MAX:
        raise argparse.ArgumentTypeError(f"{v} must be in [{PRIORITY_MIN}, {PRIORITY_MAX}]")
    return v


def freeze_heap() -> None:
    """Collect once, then move every object allocated so far (modules, configuration, the world, the server)
    out of the cyclic collector's reach (``gc.freeze``), just before the process starts serving. Without it a
    full collection walks all of them (about 45k objects here: 15-40 ms of CPU, more on a loaded machine) at
    whatever moment the allocation count says, and a real-time vehicle or relay sends nothing meanwhile: the
    companion then sees a burst of late periods and answers only the newest (docs/realtime.md). What is
    allocated while serving is still collected as usual, and cheaply. (The companion does the same at
    start-up: companion/runtime/lifecycle.py.)"""
    gc.collect()
    gc.freeze()
