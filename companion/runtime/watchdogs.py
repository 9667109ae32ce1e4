"""The flight's wall-clock watchdogs, on their own timer and an injected clock.

Telemetry staleness (no ATTITUDE or LOCAL_POSITION_NED for ``telemetry_stale_s``) and a lost heartbeat
(``heartbeat_lost_s``) are judged against the clock given to :class:`Watchdogs`, not against the time the
loop last got round to reading the socket: :meth:`Watchdogs.check` runs between two polls of the link (each
poll is bounded, companion/mavlink/link.py), at most once per ``check_every_s`` of that clock, so an abort is
raised within one poll budget plus one check interval of its cause, however much is waiting in the socket.

The per-step checks (estimator health, repeated infeasibility) live with the step (companion/runtime/loop.py);
this module holds the counters they need.
"""

from __future__ import annotations

from typing import Callable

from companion.config.companion import WatchdogSettings


class StreamStats:
    """Distinct vehicle timestamps of one stream, for the rate check and the staleness watchdog."""

    def __init__(self) -> None:
        self.count = 0
        self.last_ms: int | None = None
        self.last_wall_s: float | None = None
        self.window_start_ms: int | None = None
        self.window_count = 0

    def seen(self, t_ms: int, wall_s: float) -> None:
        self.last_wall_s = wall_s
        if t_ms != self.last_ms:
            self.count += 1
            self.last_ms = t_ms
            if self.window_start_ms is None:
                self.window_start_ms = t_ms  # the window starts at its first sample
                self.window_count = 0
            else:
                self.window_count += 1

    def open_window(self) -> None:
        """Measure from the next sample on (samples before the rate request took effect do not count)."""
        self.window_start_ms = None
        self.window_count = 0

    def rate_hz(self) -> float:
        """Samples per second of vehicle time over the window: (n − 1) intervals over their span."""
        if self.window_start_ms is None or self.last_ms is None or self.last_ms <= self.window_start_ms:
            return 0.0
        return self.window_count / ((self.last_ms - self.window_start_ms) / 1000.0)


class Watchdogs:
    """Telemetry and heartbeat watchdogs. ``clock`` is the wall clock (monotonic seconds) the link stamps
    samples with; tests inject a fake one. Armed by :meth:`arm` once the streams are established."""

    def __init__(self, cfg: WatchdogSettings, clock: Callable[[], float], check_every_s: float) -> None:
        self.cfg = cfg
        self.clock = clock
        self.check_every_s = check_every_s
        self.attitude = StreamStats()
        self.position = StreamStats()
        self.armed = False
        self._next_check_s = -float("inf")
        self.checks = 0

    def arm(self) -> None:
        self.armed = True

    def check(self, heartbeat_wall_s: float | None, force: bool = False) -> str | None:
        """The reason to abort, or None. Runs at most once per ``check_every_s`` unless ``force``."""
        if not self.armed:
            return None
        now = self.clock()
        if not force and now < self._next_check_s:
            return None
        self._next_check_s = now + self.check_every_s
        self.checks += 1
        stale = self.cfg.telemetry_stale_s
        for name, st in (("ATTITUDE", self.attitude), ("LOCAL_POSITION_NED", self.position)):
            if st.last_wall_s is not None and now - st.last_wall_s > stale:
                return f"telemetry stale: no {name} for {now - st.last_wall_s:.2f} s (limit {stale} s)"
        lost = self.cfg.heartbeat_lost_s
        if heartbeat_wall_s is not None and now - heartbeat_wall_s > lost:
            return f"vehicle heartbeat lost for {now - heartbeat_wall_s:.2f} s (limit {lost} s)"
        return None
