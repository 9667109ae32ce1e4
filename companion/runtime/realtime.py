"""The real-time scheduling option (config ``realtime``, ``companion fly --rt-priority N``).

Robotics middleware offers the same three knobs: the control loop's thread under ``SCHED_FIFO`` at a given
priority (1..99), so that no normal-priority process (a camera pipeline, logging, a build) delays an answer;
optionally pinned to one CPU (``sched_setaffinity``); optionally its memory locked (``mlockall``), so that
no page fault on a swapped-out page stalls a step. The companion is one thread, so the process is what gets
scheduled. The loop sleeps in ``select`` between periods, so it never holds a CPU it does not use; Linux
also keeps 5 % of each second for normal tasks (``sched_rt_runtime_us``).

When the OS refuses (not root, no CAP_SYS_NICE, an RLIMIT_RTPRIO of 0, a container without the capability)
one line says what was refused and why, and the flight goes on at normal priority: a companion that cannot
get real time still flies, degraded, rather than not at all.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
from dataclasses import dataclass

log = logging.getLogger(__name__)

MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass(frozen=True)
class RealtimeRequest:
    priority: int = 0  # 1..99: SCHED_FIFO at this priority; 0: normal scheduling
    cpu: int | None = None  # pin to this CPU
    lock_memory: bool = False  # mlockall(MCL_CURRENT | MCL_FUTURE)

    @property
    def any(self) -> bool:
        return self.priority > 0 or self.cpu is not None or self.lock_memory


def _mlockall() -> None:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def apply_realtime(req: RealtimeRequest, pid: int = 0) -> dict:
    """Apply what ``req`` asks for to process ``pid`` (0: this one). Never raises: what the OS refused is
    logged (one line each) and reported in the returned status (the summary's ``realtime``)."""
    status: dict = {"requested": {"priority": req.priority, "cpu": req.cpu, "lock_memory": req.lock_memory},
                    "policy": "normal", "priority": 0, "cpu": None, "memory_locked": False, "refused": []}
    if req.priority > 0:
        try:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(req.priority))
            status["policy"], status["priority"] = "SCHED_FIFO", req.priority
            log.info("real time: control loop under SCHED_FIFO priority %d", req.priority)
        except (OSError, AttributeError, ValueError) as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            status["refused"].append(f"SCHED_FIFO priority {req.priority}: {why}")
            log.warning("real time refused: SCHED_FIFO priority %d: %s (needs root or CAP_SYS_NICE, or "
                        "RLIMIT_RTPRIO >= %d); flying at normal priority", req.priority, why, req.priority)
    if req.cpu is not None:
        try:
            os.sched_setaffinity(pid, {req.cpu})
            status["cpu"] = req.cpu
            log.info("real time: pinned to CPU %d", req.cpu)
        except (OSError, AttributeError, ValueError) as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            status["refused"].append(f"CPU {req.cpu}: {why}")
            log.warning("real time refused: pinning to CPU %d: %s; running on any CPU", req.cpu, why)
    if req.lock_memory:
        try:
            _mlockall()
            status["memory_locked"] = True
            log.info("real time: memory locked (mlockall)")
        except OSError as exc:
            why = exc.strerror or str(exc)
            status["refused"].append(f"mlockall: {why}")
            log.warning("real time refused: mlockall: %s (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK); memory not locked",
                        why)
    return status


def process_age_s() -> float | None:
    """Seconds since this process started (Linux: /proc), None where that is not known."""
    try:
        with open("/proc/self/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        start_ticks = int(fields[19])  # field 22 of stat(5); fields[0] is field 3
        with open("/proc/uptime", "rb") as fh:
            uptime_s = float(fh.read().split()[0])
        return max(0.0, uptime_s - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None
