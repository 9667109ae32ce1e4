"""A known defect, stated as a test (docs/sitl-ardupilot.md, session 6, S6.5): telemetry that keeps being read,
but old, is not judged stale.

On ArduCopter SITL over TCP (lifted scenario c, flight c-3, 1-minute load 7.6 -> 10.2) the companion fell behind
its stream: every poll still read an ATTITUDE, but one up to 0.93 s old (read time minus time_boot_ms), for
about 3 s. The stale-telemetry watchdog (and the loop's backlog drain) judge staleness by the wall time since a
sample was last *read* (``StreamStats.last_wall_s``), so neither fired; the controller flew on a state ~0.8 s
old and the vehicle flipped into the ground. The behaviour wanted: a sample read on time but older than
``watchdog.telemetry_stale_s`` (its age measured from the vehicle clock, e.g. read time − time_boot_ms against
the flight's freshest offset) is stale. Strict xfail until that is built: when it is, this test passes and
the marker must go."""

from __future__ import annotations

import pytest

from companion.config.companion import load_companion_config
from companion.runtime.watchdogs import Watchdogs
from test_fly_loop import ROOT, FakeClock


@pytest.mark.xfail(strict=True, reason="known defect (docs/sitl-ardupilot.md S6.5): staleness is judged by the "
                                       "wall time since a sample was read, not by its age")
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
