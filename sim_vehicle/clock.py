"""The vehicle's time: the physics grid and its control periods (:class:`VehicleClock`), and how a period's
wait ends (:class:`Pacer`): in lockstep, when the setpoint stamped with the period's time arrives (or a
wall-clock timeout); otherwise at a wall-clock deadline, paced at the speed-up factor.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Callable

log = logging.getLogger("sim_vehicle")


@dataclass(frozen=True)
class TimeMode:
    lockstep: bool = False
    speedup: float = 1.0

    def describe(self) -> str:
        pace = "real time" if self.speedup == 1.0 else f"speed-up {self.speedup:g}"
        return f"lockstep (else {pace})" if self.lockstep else pace


class VehicleClock:
    """Vehicle time on the physics grid: ``tick`` physics steps of ``dt_s`` since boot; a control period is
    ``substeps`` ticks. Mission time counts from ``mission_start_tick`` (None before mission start)."""

    def __init__(self, physics_rate_hz: float, substeps: int) -> None:
        self.substeps = substeps
        self.dt_s = 1.0 / physics_rate_hz
        self.period_s = substeps * self.dt_s
        self.ms_per_tick = 1000.0 / physics_rate_hz
        self.tick = 0
        self.mission_start_tick: int | None = None

    def vehicle_time_s(self) -> float:
        return self.tick * self.dt_s

    def time_boot_ms(self, tick: int | None = None) -> int:
        return int(round((self.tick if tick is None else tick) * self.ms_per_tick))

    def time_boot_ns(self) -> int:
        """Vehicle time in ns, rounded (not truncated: int(tick * dt * 1e9) is 1 ns short for about 1 % of the
        periods at 1 kHz, e.g. tick 4100; a TIMESYNC answered in the period its request names must then give a
        round trip of exactly 0)."""
        return int(round(self.tick * self.ms_per_tick * 1e6))

    def mission_time_s(self, tick: int | None = None) -> float:
        if self.mission_start_tick is None:
            return 0.0
        return ((self.tick if tick is None else tick) - self.mission_start_tick) * self.dt_s

    def period_index(self) -> int:
        return self.tick // self.substeps

    def hold_period(self) -> None:
        """One control period passes with the state held (before mission start; the period OFFBOARD is
        entered in)."""
        self.tick += self.substeps


class Pacer:
    """Ends each control period's wait. ``expect(t_ms)`` after the telemetry of a period is sent: in lockstep
    the wait lasts until ``setpoint_accepted`` sees that time_boot_ms (while the client is in step: the last
    period's awaited setpoint came, or a valid setpoint came within ``stream_loss_s`` of wall clock), or
    ``lockstep_timeout_s`` (counted in ``timeouts``). Otherwise the period ends at a wall-clock deadline,
    ``period_s / speedup`` after the last.

    The wall-clock rule alone judged the stream lost when the vehicle itself was not run for ``stream_loss_s``
    between a setpoint and its next wait (a loaded machine): that period then ended without its setpoint and
    was not counted, the next ones were paced, and the client found several periods at once
    (docs/defects-19.md, session 6). A client that answered the last period is in step, however long the
    vehicle took since: the wall clock only decides after a period without its setpoint.
    """

    def __init__(self, time_mode: TimeMode, period_s: float, lockstep_timeout_s: float, lockstep_spin_s: float,
                 stream_loss_s: float, wall_clock: Callable[[], float]) -> None:
        self.time_mode = time_mode
        self.period_s = period_s
        self.lockstep_timeout_s = lockstep_timeout_s
        self.lockstep_spin_s = lockstep_spin_s
        self.stream_loss_s = stream_loss_s
        self.wall = wall_clock
        self.awaiting_ms: int | None = None
        self.answered = False
        self.in_step = False  # the last period's wait ended with its awaited setpoint
        self.waiting_for_setpoint = False  # inside a lockstep wait: vehicle time stands still at the period
        self.period_start_wall = 0.0  # when this period's telemetry went out (expect)
        self.last_setpoint_wall: float | None = None
        self.timeouts = 0
        self.next_deadline = 0.0

    def expect(self, time_boot_ms: int | None) -> None:
        """The setpoint this period waits for (None: none, the period is paced)."""
        self.awaiting_ms = time_boot_ms
        self.answered = False
        self.period_start_wall = self.wall()

    def in_period_ns(self, period_ns: int) -> int:
        """How far into the period the vehicle clock is now (ns), for a TIMESYNC reply: 0 inside a lockstep wait
        (vehicle time stands still until the setpoint comes); in a paced period of a lockstep vehicle (before
        the stream is in step) the wall time since the period began, at the speed-up, at least 1 ns and less
        than a period. So a round trip of 0 means the request came while the vehicle waited for that period's
        setpoint, and the next period it sends is the next one (docs/defects-19.md, session 6). A vehicle that
        is not in lockstep mode keeps its period's time (0)."""
        if self.waiting_for_setpoint or not self.time_mode.lockstep:
            return 0
        ns = int(round((self.wall() - self.period_start_wall) * self.time_mode.speedup * 1e9))
        return min(max(ns, 1), period_ns - 1)

    def setpoint_accepted(self, time_boot_ms: int) -> None:
        self.last_setpoint_wall = self.wall()
        if self.awaiting_ms is not None and time_boot_ms == self.awaiting_ms:
            self.answered = True

    def stream_live(self, now: float) -> bool:
        """The client is in step (it answered the last period), or a setpoint came within stream_loss_s."""
        if self.in_step:
            return True
        t = self.last_setpoint_wall
        return t is not None and now - t < self.stream_loss_s

    def wait(self, drain: Callable[[], None], poll: Callable[[float], None], stopped: Callable[[], bool]) -> None:
        """Wait for the period's end, handing inbound traffic to ``drain()`` (non-blocking) and
        ``poll(timeout_s)`` (blocking) meanwhile; ``stopped()`` ends the wait early."""
        try:
            self._wait(drain, poll, stopped)
        finally:
            self.in_step = self.answered and self.awaiting_ms is not None

    def _wait(self, drain: Callable[[], None], poll: Callable[[float], None], stopped: Callable[[], bool]) -> None:
        now = self.wall()
        if self.time_mode.lockstep and self.awaiting_ms is not None and self.stream_live(now):
            self._wait_for_setpoint(now, drain, poll, stopped)
            return
        self.next_deadline += self.period_s / self.time_mode.speedup
        if now - self.next_deadline > 0.2:  # far behind: do not try to catch up in a burst
            self.next_deadline = now
        while not stopped():
            remaining = self.next_deadline - now
            if remaining <= 0.0:
                poll(0.0)
                return
            poll(remaining)
            now = self.wall()

    def _wait_for_setpoint(self, now: float, drain: Callable[[], None], poll: Callable[[float], None],
                           stopped: Callable[[], bool]) -> None:
        self.waiting_for_setpoint = True
        try:
            self._wait_in_step(now, drain, poll, stopped)
        finally:
            self.waiting_for_setpoint = False

    def _wait_in_step(self, now: float, drain: Callable[[], None], poll: Callable[[float], None],
                      stopped: Callable[[], bool]) -> None:
        t_end = now + self.lockstep_timeout_s
        # Spin briefly first: waking a blocked process costs ~80 us on this machine class, far more
        # than a fast client needs to answer. Then block in select() until the timeout.
        spin_end = now + self.lockstep_spin_s
        while not self.answered and now < spin_end and not stopped():
            drain()
            if not self.answered:
                os.sched_yield()  # on a busy machine the client may need this very core
            now = self.wall()
        while not self.answered and not stopped():
            remaining = t_end - now
            if remaining <= 0.0:
                self.timeouts += 1
                if self.timeouts <= 5 or self.timeouts % 100 == 0:
                    log.warning("lockstep: no setpoint for time_boot_ms %d within %.3f s (%d timeouts)",
                                self.awaiting_ms, self.lockstep_timeout_s, self.timeouts)
                break
            poll(remaining)
            now = self.wall()
        self.next_deadline = now
