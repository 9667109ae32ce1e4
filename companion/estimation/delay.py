"""Dead-time compensation: the link's round trip measured in vehicle time, and the state predicted across it.

A setpoint computed for the telemetry of vehicle time T reaches the vehicle at T + D, where D is the round trip
(telemetry down, setpoint up; ~1 ms on loopback, 40 ms behind a relay that delays each way by 20 ms; zero in
lockstep, where the vehicle waits). It then acts over [T + D, T + D + dt]. The controller should therefore act on
x(T + D), which is x(T) carried forward with the inputs already sent and still to be applied over [T, T + D]
(a Smith predictor). :class:`RoundTripEstimator` measures D with TIMESYNC: the companion sends ts1 = T (ns, the
vehicle clock) beside its setpoint, the vehicle answers tc1 = its clock when the request arrived, so tc1 − ts1 is
the round trip in vehicle time, whatever the wall clock does. The median of the last samples is used, in whole
control periods. :class:`InputSchedule` keeps the inputs with the vehicle time each takes effect; its
:meth:`InputSchedule.predict` integrates the planar model across the horizon. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from statistics import median

from companion.model.dynamics import State6
from companion.model.params import ModelParams


class RoundTripEstimator:
    def __init__(self, period_s: float, max_delay_s: float, window: int = 9, autopilot_delay_s: float = 0.0) -> None:
        if period_s <= 0.0 or max_delay_s < 0.0 or window < 1 or not autopilot_delay_s >= 0.0:
            raise ValueError("period_s > 0, max_delay_s >= 0, window >= 1 and autopilot_delay_s >= 0 are required")
        self.period_s = period_s
        self.max_delay_s = max_delay_s
        # the autopilot's own dead time from a setpoint's arrival to the moment it makes (PX4 SIH: ~30 ms, fitted
        # from recorded flights); TIMESYNC measures only the link's round trip, so it is added to it
        self.autopilot_delay_s = autopilot_delay_s
        self._samples: deque[float] = deque(maxlen=window)
        self.samples = 0
        self.rejected = 0
        self.clipped = 0

    def clear(self) -> None:
        """Forget the recent samples (the counters stay): round trips from before the loop was closed."""
        self._samples.clear()

    def add(self, round_trip_s: float) -> bool:
        """One TIMESYNC round trip in vehicle time; negative or absurd ones (> 10 × max) are rejected."""
        if not (0.0 <= round_trip_s <= 10.0 * max(self.max_delay_s, self.period_s)):
            self.rejected += 1
            return False
        self._samples.append(round_trip_s)
        self.samples += 1
        return True

    @property
    def round_trip_s(self) -> float:
        """The median of the recent samples (0 with none)."""
        return median(self._samples) if self._samples else 0.0

    @property
    def periods(self) -> int:
        """The dead time D = round trip + the autopilot's own delay, in whole control periods, capped at
        max_delay_s."""
        d = self.round_trip_s + self.autopilot_delay_s
        if d > self.max_delay_s:
            d = self.max_delay_s
        return int(d / self.period_s + 0.5)


class InputSchedule:
    """(vehicle time from which it acts, F_N, M_Nm, the normalised command sent) in time order; the input at t is
    the last one starting ≤ t."""

    def __init__(self, default: tuple[float, float], horizon_s: float, default_command: float = 0.0) -> None:
        self.default = default
        self.default_command = default_command
        self.horizon_s = horizon_s
        self._items: list[tuple[float, float, float, float]] = []

    def add(self, t_s: float, thrust_n: float, moment_nm: float, command: float = 0.0) -> float:
        """Record an input acting from ``t_s``; a time before the last one is moved to it (the schedule cannot
        run backwards when the measured delay shrinks). Returns the time used."""
        items = self._items
        if items and t_s <= items[-1][0]:
            t_s = items[-1][0]
            items.pop()
        items.append((t_s, thrust_n, moment_nm, command))
        return t_s

    def _index(self, t_s: float) -> int:
        """Index of the input acting at t_s (-1: before the first); drops what is older than t − horizon."""
        items = self._items
        drop = 0
        while drop + 1 < len(items) and items[drop + 1][0] <= t_s - self.horizon_s:
            drop += 1
        if drop:
            del items[:drop]
        i = bisect_right(items, (t_s, math.inf, math.inf, math.inf)) - 1
        return i

    def at(self, t_s: float) -> tuple[float, float]:
        """The input acting at ``t_s``."""
        i = self._index(t_s)
        if i < 0:
            return self.default
        it = self._items[i]
        return it[1], it[2]

    def command_at(self, t_s: float) -> float:
        """The normalised command acting at ``t_s`` (``default_command`` before the first one)."""
        i = self._index(t_s)
        return self._items[i][3] if i >= 0 else self.default_command

    def predict(self, x: State6, t0_s: float, t1_s: float, step_s: float, params: ModelParams) -> State6:
        """x(t1) from x(t0) with the scheduled inputs, in steps of at most ``step_s`` split at input changes.

        Each step holds (F, M) constant: the attitude is integrated exactly (θ̈ = −M/J), and the translation with
        the thrust direction at the step's mid-attitude (second order, one sin/cos pair a step: the loop runs
        this across the whole round trip on every control step).
        """
        items = self._items
        i = self._index(t0_s)
        n = len(items)
        m, J, g = params.mass_kg, params.inertia_kg_m2, params.gravity_m_s2
        px, py, th, vx, vy, w = x
        t = t0_s
        while t < t1_s - 1e-12:
            if i >= 0:
                F, M = items[i][1], items[i][2]
            else:
                F, M = self.default
            nxt = t + step_s
            if nxt > t1_s:
                nxt = t1_s
            if i + 1 < n and items[i + 1][0] < nxt - 1e-12:
                nxt = items[i + 1][0]
            h = nxt - t
            alpha = -M / J
            th_mid = th + 0.5 * h * w + 0.125 * alpha * h * h
            a = F / m
            ax, ay = a * math.sin(th_mid), a * math.cos(th_mid) - g
            px += h * vx + 0.5 * ax * h * h
            py += h * vy + 0.5 * ay * h * h
            vx += ax * h
            vy += ay * h
            th += h * w + 0.5 * alpha * h * h
            w += alpha * h
            t = nxt
            if i + 1 < n and items[i + 1][0] <= t + 1e-12:
                i += 1
        return (px, py, th, vx, vy, w)
