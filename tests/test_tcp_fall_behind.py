"""A companion that falls behind its TCP stream (docs/sitl-ardupilot.md, session 6, S6.5: ArduCopter SITL c-3),
reproduced with real processes: the bundled vehicle's ArduPilot personality serving TCP in real time, ``companion
fly`` connected with ``tcp:`` (``companion demo --vehicle-config config/vehicle_ardupilot.yaml --tcp
--realtime``), and a companion whose reader is slowed in the middle of its mission: from mission time
SLOW_FROM_S to SLOW_UNTIL_S every message it decodes and dispatches costs SLOW_MSG_S more (a sleep in the
companion process, put there by this test's wrapper, not by the product; c-3's reader was slowed by a machine
at load 10), so that reading one vehicle period (ATTITUDE, LOCAL_POSITION_NED and the rest) takes longer than
the period (4 ms). That is c-3's situation: each poll reads within its budget, the socket is never empty, and
the reader falls further behind the vehicle with every period.

Judged on the vehicle's side: its own tlog records, with its wall clock, every ATTITUDE it sent and every
SET_ATTITUDE_TARGET it received (stamped with the time_boot_ms of the ATTITUDE it answers). The age of the state
a received setpoint was computed from is the vehicle's time when it arrived (its newest ATTITUDE sent by then)
minus the setpoint's stamp. The companion must catch up to fresh telemetry or abort: no setpoint the vehicle
received may answer a state older than ``watchdog.telemetry_stale_s``; the truth shows no ground impact and no
collision; the companion's steps.csv shows the catch-up (periods skipped in the slowed window, not a growing
lag). Before the age watchdog and the TCP catch-up, the ages grew to the whole slowed window's lag (> 1 s)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from companion.config import load_scenario
from companion.config.companion import load_companion_config
from companion.lab.demo import DemoOptions, run_demo

ROOT = Path(__file__).resolve().parents[1]
SCEN_A = ROOT / "config" / "scenarios" / "a.yaml"
SLOW_FROM_S, SLOW_UNTIL_S, SLOW_MSG_S = 2.0, 6.0, 0.0025

WRAPPER = f"""
import sys, time
import companion.mavlink.link as K
import companion.runtime.loop as L
slow = [False]
_step = L.PeriodLoop._control_step
def step(self, t_ms, *a, **k):
    slow[0] = self.mission_t0_ms is not None and {SLOW_FROM_S} <= (t_ms - self.mission_t0_ms) / 1000.0 < {SLOW_UNTIL_S}
    return _step(self, t_ms, *a, **k)
_dispatch = K.Link._dispatch
def dispatch(self, msg, arrival_ns):
    if slow[0]:
        time.sleep({SLOW_MSG_S})
    return _dispatch(self, msg, arrival_ns)
L.PeriodLoop._control_step = step
K.Link._dispatch = dispatch
from companion.cli import main
sys.exit(main(sys.argv[1:]))
"""


class _SlowCompanion:
    """``spawn`` hook: ``companion fly`` runs through WRAPPER (the same command line after ``-c``)."""

    def __init__(self):
        self.wrapped = 0

    def __call__(self, cmd, **kw):
        if "fly" in cmd and any("companion.cli" in c for c in cmd):
            self.wrapped += 1
            i = cmd.index("-c")
            cmd = [*cmd[:i], "-c", WRAPPER, *cmd[i + 2:]]
        return subprocess.Popen(cmd, **kw)


def _vehicle_side_ages(tlog: Path, t0_ms: int) -> list[tuple[int, float]]:
    """(stamp, age s) of every SET_ATTITUDE_TARGET the vehicle received from mission start on (its tlog)."""
    m = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    newest_sent_ms = None
    out = []
    while True:
        msg = m.recv_match(type=["ATTITUDE", "SET_ATTITUDE_TARGET"])
        if msg is None:
            break
        if msg.get_type() == "ATTITUDE" and msg.get_srcSystem() == 1:
            newest_sent_ms = msg.time_boot_ms if newest_sent_ms is None else max(newest_sent_ms, msg.time_boot_ms)
        elif msg.get_type() == "SET_ATTITUDE_TARGET" and newest_sent_ms is not None and msg.time_boot_ms >= t0_ms:
            out.append((msg.time_boot_ms, (newest_sent_ms - msg.time_boot_ms) / 1000.0))
    return out


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_companion_that_falls_behind_its_tcp_stream_catches_up_or_aborts_never_flies_old_state(tmp_path):
    sc = load_scenario(SCEN_A)
    stale_s = load_companion_config(ROOT / "config" / "companion.yaml").watchdog.telemetry_stale_s
    out = tmp_path / "behind"
    spawn = _SlowCompanion()
    res = run_demo(DemoOptions(scenario_path=SCEN_A, out_dir=out, realtime=True, seed=3, timeout_s=240,
                               vehicle_config=ROOT / "config" / "vehicle_ardupilot.yaml", transport="tcp",
                               allow_companion_failure=True, plots=False, spawn=spawn), sc)
    assert spawn.wrapped == 1
    comp = json.loads((out / "companion" / "summary.json").read_text())
    truth = json.loads((out / "vehicle" / "truth_summary.json").read_text())
    t0_ms = comp["mission_start_time_boot_ms"]
    assert t0_ms is not None, "the mission never started"
    ages = _vehicle_side_ages(out / "vehicle" / "vehicle.tlog", t0_ms)
    with open(out / "companion" / "steps.csv", newline="") as fh:
        steps = [(float(r["t_s"]), int(float(r["time_boot_ms"]))) for r in csv.DictReader(fh)]
    slowed = [s for s in steps if SLOW_FROM_S <= s[0] < SLOW_UNTIL_S]
    # the stimulus worked: in the slowed window the companion answered fewer periods than the vehicle sent
    assert slowed and len(slowed) < 0.8 * (SLOW_UNTIL_S - SLOW_FROM_S) * 250
    worst = max(a for _, a in ages)
    print(f"companion exit {res.companion_exit} ({comp.get('exit_reason')}); steps in the slowed window {len(slowed)}; "
          f"worst age of a setpoint's state on the vehicle {worst:.3f} s; backlog_drains {comp['backlog_drains']}, "
          f"stale_frames {comp['link'].get('stale_frames')}; final error {res.summary.get('final_error_m')}")
    assert worst <= stale_s, f"the vehicle received a setpoint computed from a state {worst:.3f} s old"
    assert truth["ground_impacts"] == 0 and not truth["collided"]
    if res.companion_exit == 0:
        # caught up: it read through to fresh telemetry (periods skipped, stale frames undecoded) and flew on
        assert comp["backlog_drains"] >= 1 and comp["link"]["stale_frames"] > 0
        assert res.summary["final_error_m"] < 0.05
    else:
        assert res.companion_exit == 7 and "telemetry stale" in comp.get("exit_reason", "")
