"""An opt-in diagnostic of the bundled vehicle's real-time period (``SIM_VEHICLE_PERIOD_TRACE=1`` in its
environment): where the wall-clock time between two periods' telemetry went when it was long.

Each period (from one period's telemetry to the next) is cut into phases: ``checks`` (the autopilot's
checks), ``emit`` (telemetry encoded and sent), ``held`` (messages held back from the last period), ``wait``
(the pacer's wait, split into ``select``: blocked in ``select`` for inbound traffic or the deadline, and
``inbound``: handling what arrived), ``integrate`` (the plant, the truth rows). File writes are timed apart
(``io_truth``, ``io_tlog``, ``io_log``: the time spent in the ``write`` system calls of truth.csv, the .tlog
and console.log, whichever phase made them), and so are the process's page faults and context switches
(``getrusage``). A period longer than ``threshold_s`` (20 ms; the period is 4 ms at 250 Hz) is recorded
with all of them; ``OUT/period_trace.json`` holds the records (the first 500) and the counts, written at
close. docs/realtime.md, session 6, has what it found.
"""

from __future__ import annotations

import json
import os
import resource
import time
from pathlib import Path
from typing import Any, Callable

ENV = "SIM_VEHICLE_PERIOD_TRACE"
PHASES = ("checks", "emit", "held", "select", "inbound", "integrate", "other")
IO_KEYS = ("io_truth", "io_tlog", "io_log")
MAX_RECORDS = 500


def enabled() -> bool:
    return os.environ.get(ENV, "") not in ("", "0")


class PeriodTrace:
    def __init__(self, threshold_s: float = 0.020, clock: Callable[[], float] = time.perf_counter) -> None:
        self.threshold_s = threshold_s
        self.clock = clock
        self.io = dict.fromkeys(IO_KEYS, 0.0)
        self._phases = dict.fromkeys(PHASES, 0.0)
        self._t = clock()
        self._period_t0: float | None = None
        self._io0 = dict(self.io)
        self._ru0 = resource.getrusage(resource.RUSAGE_SELF)
        self.periods = 0
        self.long_periods = 0
        self.max_period_s = 0.0
        self.records: list[dict[str, Any]] = []
        self.label: Callable[[], Any] = lambda: None

    def mark(self, phase: str) -> None:
        """The time since the last mark belongs to ``phase``."""
        t = self.clock()
        self._phases[phase] += t - self._t
        self._t = t

    def period_start(self) -> None:
        """A period's telemetry is about to be sent: close the last period (from the last call to this one)."""
        t = self.clock()
        self._phases["other"] += t - self._t
        self._t = t
        t0 = self._period_t0
        if t0 is not None:
            dur = t - t0
            self.periods += 1
            self.max_period_s = max(self.max_period_s, dur)
            if dur > self.threshold_s:
                self.long_periods += 1
                if len(self.records) < MAX_RECORDS:
                    ru = resource.getrusage(resource.RUSAGE_SELF)
                    r0 = self._ru0
                    rec: dict[str, Any] = {"at": self.label(), "period_ms": round(dur * 1e3, 3)}
                    rec.update({k + "_ms": round(v * 1e3, 3) for k, v in self._phases.items()})
                    rec.update({k + "_ms": round((self.io[k] - self._io0[k]) * 1e3, 3) for k in IO_KEYS})
                    rec.update({"majflt": ru.ru_majflt - r0.ru_majflt, "minflt": ru.ru_minflt - r0.ru_minflt,
                                "nvcsw": ru.ru_nvcsw - r0.ru_nvcsw, "nivcsw": ru.ru_nivcsw - r0.ru_nivcsw,
                                "cpu_ms": round((ru.ru_utime + ru.ru_stime - r0.ru_utime - r0.ru_stime) * 1e3, 3)})
                    self.records.append(rec)
        self._period_t0 = t
        for k in self._phases:
            self._phases[k] = 0.0
        self._io0 = dict(self.io)
        self._ru0 = resource.getrusage(resource.RUSAGE_SELF)

    def summary(self) -> dict[str, Any]:
        return {"threshold_ms": self.threshold_s * 1e3, "periods": self.periods, "long_periods": self.long_periods,
                "max_period_ms": round(self.max_period_s * 1e3, 3), "records": self.records}

    def write(self, out_dir: str | Path) -> None:
        Path(out_dir, "period_trace.json").write_text(json.dumps(self.summary(), indent=1) + "\n")


class TimedWrites:
    """A file object whose ``write`` calls (and so the system calls a full buffer makes) are timed into
    ``trace.io[key]``; everything else is the wrapped file's."""

    def __init__(self, f: Any, trace: PeriodTrace, key: str) -> None:
        self._f, self._trace, self._key = f, trace, key

    def write(self, b: Any) -> Any:
        tr = self._trace
        t = tr.clock()
        try:
            return self._f.write(b)
        finally:
            tr.io[self._key] += tr.clock() - t

    def flush(self) -> None:
        tr = self._trace
        t = tr.clock()
        try:
            self._f.flush()
        finally:
            tr.io[self._key] += tr.clock() - t

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)
