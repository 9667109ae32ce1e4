"""The flight's wall-clock watchdogs, on their own timer and an injected clock.

Telemetry staleness and a lost heartbeat (``heartbeat_lost_s``) are judged against the clock given to
:class:`Watchdogs`, not against the time the loop last got round to reading the socket: :meth:`Watchdogs.check`
runs between two polls of the link (each poll is bounded, companion/mavlink/link.py), at most once per
``check_every_s`` of that clock, so an abort is raised within one poll budget plus one check interval of its
cause, however much is waiting in the socket.

Telemetry is judged by its *age*, not by when it was read (docs/sitl-ardupilot.md, session 6, S6.5: a
companion that fell behind its TCP stream read an ATTITUDE every poll, but up to 0.93 s old, and flew on it).
A stream is stale when its newest sample is older than ``watchdog.telemetry_stale_s`` (one limit for both
ways of being stale: a sample 0.5 s old is as wrong to fly on whether it came late or not at all). The age of
the newest sample (vehicle time ``t``) at wall time ``now`` is ``now - (t + ref)``, where ``ref`` is the
stream's *anchor*, the wall-minus-vehicle offset of a sample known to be fresh:

- ``ref`` is the smallest offset ``wall_read - t`` seen since the last re-anchoring: a sample that arrives
  earlier relative to its vehicle time than any before shows that those were older than they looked. A
  vehicle clock that runs faster than the wall (the bundled vehicle in lockstep at rest, 10x) keeps lowering
  it, and the age stays the transport delay.
- The offset of a sample grows without a backlog when the vehicle clock runs *slower* than the wall (a
  lockstep vehicle on a loaded machine, a SITL slower than real time). A fixed anchor would then make every
  sample look older by the accumulated difference, without bound, and abort sound flights. So the anchor is
  re-set (:meth:`Watchdogs.caught_up`) to the newest sample's offset after every poll that read the link
  *empty*: nothing newer was waiting, so that sample is the newest the vehicle has sent that reached us, and
  it is fresh by construction. In lockstep every poll reads the socket empty (the vehicle waits for our
  answer before it sends the next period), so lockstep flights are never judged by a drifting anchor.
- A reader that falls behind (c-3) shows as data still pending after the poll's read budget (``Link.backlog``:
  bytes in the TCP socket, datagrams in the UDP queue), poll after poll, and the loop's catch-up
  (companion/runtime/loop.py ``_drain_if_behind``) could not read through it either: the anchor is then not
  re-set, every period read is a period further behind, and the age grows with the backlog, wall second for
  wall second, until the watchdog aborts at ``telemetry_stale_s``.
- A stream that stops delivers no new sample: its age is then at least the wall time since the newest one
  was read (``now - last_wall_s``, the former rule, which this one contains).
- Only plausible samples move the age: one not newer than the newest so far (out of order, a repeat, a clock
  that jumped back) leaves it as it is, and so does one stamped more than :data:`MAX_AHEAD_S` ahead of the
  anchor (a spoofed or corrupted stamp; a genuine sample is never fresher than the anchor by more than the
  vehicle clock can run ahead of the wall between two polls, milliseconds even at the lockstep's 10x): else one
  such frame would set the anchor a day ahead and every genuine sample after it would look a day old. A
  vehicle clock that really jumped makes the stream stale, as the estimator's own clock-fault check would.

What this does not see: a path that delays everything but leaves our socket empty (a proxy that fell
behind, e.g. MAVProxy on a loaded machine). The TIMESYNC round trip measures that one
(companion/runtime/flight.py); it is not part of this watchdog.

The per-step checks (estimator health, repeated infeasibility) live with the step (companion/runtime/loop.py);
this module holds the counters they need.
"""

from __future__ import annotations

from typing import Callable

from companion.config.companion import WatchdogSettings

MAX_AHEAD_S = 1.0  # a sample this much fresher than the anchor is implausible (see the module's docstring)


class StreamStats:
    """Distinct vehicle timestamps of one stream, for the rate check and the staleness watchdog."""

    def __init__(self) -> None:
        self.count = 0
        self.last_ms: int | None = None
        self.last_wall_s: float | None = None
        self.window_start_ms: int | None = None
        self.window_count = 0
        self.age_ms: int | None = None  # the newest plausible vehicle time (what the age is of)
        self.last_offset_s: float | None = None  # wall_read - vehicle time of that sample
        self.ref_offset_s: float | None = None  # the anchor: the offset of a sample known to be fresh (see above)
        self.max_age_s = 0.0  # the largest age the watchdog measured (armed)
        self.implausible = 0  # samples stamped more than MAX_AHEAD_S ahead of the anchor: not counted for the age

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
        if self.age_ms is not None and t_ms <= self.age_ms:
            return  # not newer than the newest: no fresher for the age
        off = wall_s - t_ms / 1000.0
        if self.ref_offset_s is not None and off < self.ref_offset_s - MAX_AHEAD_S:
            self.implausible += 1
            return
        self.age_ms = t_ms
        self.last_offset_s = off
        if self.ref_offset_s is None or off < self.ref_offset_s:
            self.ref_offset_s = off

    def anchor(self) -> None:
        """The newest sample is known to be fresh (the poll that read it left nothing waiting): re-anchor."""
        if self.last_offset_s is not None:
            self.ref_offset_s = self.last_offset_s

    def age_s(self, now_s: float) -> float | None:
        """How old the newest sample is at wall time ``now_s`` (see the module's docstring); None before one."""
        if self.age_ms is None or self.ref_offset_s is None:
            return None
        return now_s - (self.age_ms / 1000.0 + self.ref_offset_s)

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
        self.caught_up()  # what came before (a vehicle restarted, its clock reset) is no reference

    def caught_up(self) -> None:
        """The link was read empty: the newest sample of each stream is fresh (re-anchors their age)."""
        self.attitude.anchor()
        self.position.anchor()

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
            age = st.age_s(now)
            if age is not None:
                st.max_age_s = max(st.max_age_s, age)
                if age > stale:
                    return (f"telemetry stale: the newest {name} (time_boot_ms {st.age_ms}) is {age:.2f} s old, "
                            f"the reader is behind its stream (limit watchdog.telemetry_stale_s {stale} s)")
        lost = self.cfg.heartbeat_lost_s
        if heartbeat_wall_s is not None and now - heartbeat_wall_s > lost:
            return f"vehicle heartbeat lost for {now - heartbeat_wall_s:.2f} s (limit {lost} s)"
        return None
