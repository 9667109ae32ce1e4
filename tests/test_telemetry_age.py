"""A defect found on ArduCopter SITL (docs/sitl-ardupilot.md, session 6, S6.5), stated as a test: telemetry
that keeps being read, but old, must be judged stale. (It was a strict xfail until the age watchdog was built:
companion/runtime/watchdogs.py.)

On ArduCopter SITL over TCP (lifted scenario c, flight c-3, 1-minute load 7.6 -> 10.2) the companion fell behind
its stream: every poll still read an ATTITUDE, but one up to 0.93 s old (read time minus time_boot_ms), for
about 3 s. The stale-telemetry watchdog (and the loop's backlog drain) judge staleness by the wall time since a
sample was last *read* (``StreamStats.last_wall_s``), so neither fired; the controller flew on a state ~0.8 s
old and the vehicle flipped into the ground. The behaviour wanted: a sample read on time but older than
``watchdog.telemetry_stale_s`` (its age measured from the vehicle clock, e.g. read time − time_boot_ms against
the flight's freshest offset) is stale. In c-3 every poll stopped at its read budget with more waiting, so no
poll told the watchdogs it had caught up (Watchdogs.caught_up is never called here, as then).

The other tests here state the constraints the age measure must keep: a lockstep vehicle whose clock runs
slower (or faster) than the wall is not judged stale as long as the polls read the link empty."""

from __future__ import annotations

import pytest

from companion.config.companion import load_companion_config
from companion.runtime.watchdogs import Watchdogs
from test_fly_loop import ROOT, FakeClock


def test_samples_read_every_period_but_older_than_the_limit_are_stale():
    cfg = load_companion_config(ROOT / "config" / "companion.yaml").watchdog
    clock = FakeClock()
    w = Watchdogs(cfg, clock, check_every_s=0.004)
    t_ms = 60_000
    for _ in range(250):  # 1 s in step: each 250 Hz period read when it is sent
        w.attitude.seen(t_ms, clock())
        w.position.seen(t_ms, clock())
        clock.t += 0.004
        t_ms += 4
    w.arm()
    assert w.check(None, force=True) is None  # fresh telemetry: no abort (the test's baseline)
    # the reader falls behind: a sample every 4 ms of wall time, but only 2 ms of vehicle time newer each, so the
    # samples read grow 2 ms older per read, until they are twice the limit old (c-3: 0.93 s)
    age_s = 0.0
    while age_s < 2.0 * cfg.telemetry_stale_s:
        w.attitude.seen(t_ms, clock())
        w.position.seen(t_ms, clock())
        clock.t += 0.004
        t_ms += 2
        age_s += 0.002
    why = w.check(None, force=True)
    assert why is not None and "stale" in why


def _fresh_baseline(cfg, clock, w, t_ms):
    for _ in range(250):
        w.attitude.seen(t_ms, clock())
        w.position.seen(t_ms, clock())
        clock.t += 0.004
        t_ms += 4
    return t_ms


@pytest.mark.parametrize("wall_per_period_s", [0.0004, 0.040])
def test_a_lockstep_vehicle_faster_or_slower_than_the_wall_is_not_stale(wall_per_period_s):
    """Lockstep: 4 ms of vehicle time per period, 0.4 ms (10x faster, at rest) or 40 ms (10x slower, a loaded
    machine) of wall time; every poll reads the link empty (the vehicle waits for the answer). 30 s of wall
    time at 10x slower is 27 s of drift against a fixed anchor: never stale."""
    cfg = load_companion_config(ROOT / "config" / "companion.yaml").watchdog
    clock = FakeClock()
    w = Watchdogs(cfg, clock, check_every_s=0.004)
    t_ms = _fresh_baseline(cfg, clock, w, 60_000)
    w.arm()
    for _ in range(int(30.0 / max(wall_per_period_s, 0.04))):
        w.attitude.seen(t_ms, clock())
        w.position.seen(t_ms, clock())
        w.caught_up()  # the poll read the link empty
        clock.t += wall_per_period_s
        t_ms += 4
        assert w.check(None, force=True) is None
    # and the same vehicle stopping still is judged stale by the wall time since the last read
    clock.t += cfg.telemetry_stale_s + 0.01
    why = w.check(None, force=True)
    assert why is not None and "no ATTITUDE for" in why


def test_a_reader_that_catches_up_is_fresh_again_and_one_that_does_not_is_stale():
    """Behind for 0.3 s (ages grow, under the limit), then one poll reads through to the newest sample and the
    link is empty: fresh. Behind again without catching up: stale once the age passes the limit."""
    cfg = load_companion_config(ROOT / "config" / "companion.yaml").watchdog
    clock = FakeClock()
    w = Watchdogs(cfg, clock, check_every_s=0.004)
    t_ms = _fresh_baseline(cfg, clock, w, 60_000)
    w.arm()
    behind_ms = 0
    for _ in range(150):  # 0.6 s of wall time, 0.3 s of vehicle time read: 0.3 s behind
        w.attitude.seen(t_ms - behind_ms, clock())
        w.position.seen(t_ms - behind_ms, clock())
        clock.t += 0.004
        t_ms += 4
        behind_ms += 2
        assert w.check(None, force=True) is None
    assert w.attitude.age_s(clock()) == pytest.approx(0.3, abs=0.01)
    w.attitude.seen(t_ms, clock())  # the catch-up: the newest sample, the link read empty
    w.position.seen(t_ms, clock())
    w.caught_up()
    assert w.attitude.age_s(clock()) == pytest.approx(0.0, abs=1e-9)
    behind_ms = 0
    why = None
    for k in range(400):
        w.attitude.seen(t_ms - behind_ms, clock())
        w.position.seen(t_ms - behind_ms, clock())
        clock.t += 0.004
        t_ms += 4
        behind_ms += 2
        why = w.check(None, force=True)
        if why is not None:
            break
    assert why is not None and "old" in why and "ATTITUDE" in why
    # aborted as the age (how far behind + the 4 ms since the read) passed the limit, not before, not much after
    assert 0.494 <= behind_ms / 1000.0 <= 0.52


class _SlowReaderLink:
    """The loop's link for a reader slower than its stream (c-3): the vehicle sends a period every 4 ms of wall
    time; each poll reads the oldest unread period and costs READ_S of wall time; more is always waiting."""

    READ_S = 0.006

    def __init__(self, inner, r, sc, clock, T0):
        self.inner, self.r, self.sc, self.clock = inner, r, sc, clock
        self.wall0, self.T0, self.next_T, self.backlog = clock(), T0, T0, True

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def vehicle_ms(self):
        return self.T0 + 4 * int((self.clock() - self.wall0) / 0.004)

    def poll(self, timeout_s):
        from test_fly_loop import _period
        self.clock.t += self.READ_S - 0.004  # _period adds 4 ms of wall time itself
        _period(self.r, self.sc, self.next_T, clock=self.clock)
        self.next_T += 4
        self.backlog = self.next_T < self.vehicle_ms()
        return 3


def test_a_loop_that_cannot_catch_up_aborts_on_the_age_before_it_flies_older_state(tmp_path):
    """The loop with a reader that cannot keep up (6 ms to read each 4 ms period): its catch-up reads on for
    DRAIN_CAP_S each poll but falls further behind; it must abort (the watchdog's abort, exit WATCHDOG) once the
    newest ATTITUDE is older than telemetry_stale_s, and never answer a state older than that."""
    from companion.exit_codes import ExitCode
    from companion.runtime.loop import FlightAbort
    from test_fly_loop import _runner, _start

    r, link, sc, clock = _runner(tmp_path, "a")
    T = _start(r, sc, clock)
    r.watchdogs.arm()
    slow = _SlowReaderLink(link, r, sc, clock, T)
    r.link = slow
    stale_s = r.cfg.watchdog.telemetry_stale_s
    ages = []
    n0 = len(link.setpoints)
    with pytest.raises(FlightAbort) as exc:
        for _ in range(2000):
            r.session.vehicle.heartbeat_wall_s = clock()
            r._pump(0.0)
            for sp in link.setpoints[n0:]:
                ages.append((slow.vehicle_ms() - sp[0]) / 1000.0)
            n0 = len(link.setpoints)
    assert exc.value.code == ExitCode.WATCHDOG and "old" in exc.value.reason and "ATTITUDE" in exc.value.reason
    assert ages and max(ages) <= stale_s + 0.01, max(ages)
    assert r.backlog_drains > 0


def test_a_stamp_far_ahead_or_behind_does_not_move_the_age():
    """One frame stamped a day ahead (spoofed, corrupted: the fuzzer's time_jump) must not set the anchor a day
    ahead (every genuine sample would then look a day old), and one stamped in the past must not make the
    stream look old; the genuine stream stays fresh. A stream whose every sample is ahead (a vehicle clock that
    really jumped) goes stale."""
    cfg = load_companion_config(ROOT / "config" / "companion.yaml").watchdog
    clock = FakeClock()
    w = Watchdogs(cfg, clock, check_every_s=0.004)
    t_ms = _fresh_baseline(cfg, clock, w, 60_000)
    w.arm()
    for k in range(500):
        if k == 100:
            w.attitude.seen(t_ms + 86_400_000, clock())  # a day ahead
        if k == 200:
            w.attitude.seen(t_ms - 3_600_000, clock())  # an hour back
        w.attitude.seen(t_ms, clock())
        w.position.seen(t_ms, clock())
        clock.t += 0.004
        t_ms += 4
        assert w.check(None, force=True) is None, k
    assert w.attitude.implausible == 1 and w.attitude.age_s(clock()) == pytest.approx(0.004, abs=1e-6)
    jumped = t_ms + 86_400_000
    why = None
    for _ in range(200):
        w.attitude.seen(jumped, clock())
        w.position.seen(t_ms, clock())
        clock.t += 0.004
        t_ms += 4
        jumped += 4
        why = w.check(None, force=True)
        if why is not None:
            break
    assert why is not None and "ATTITUDE" in why and "old" in why
