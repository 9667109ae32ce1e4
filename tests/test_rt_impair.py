"""`companion impair`'s load levels: cpu=N and flood=RATE parse, their processes run in their own process
groups and are gone after the run (also on failure), the flood really arrives, and an aborted flight is
never "goal: met"."""

from __future__ import annotations

import json
import os
import socket
import time

import pytest

from companion.lab.impair import BesideTheFlight, aggregate, format_aggregate, format_table, parse_level


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_cpu_and_flood_levels_parse_and_are_inside_the_envelope():
    c = parse_level("cpu=2")
    assert c.cpu == 2 and c.nominal and c.relay_args == () and c.name == "cpu 2 busy"
    f = parse_level("flood=10000")
    assert f.flood_hz == 10000.0 and f.nominal
    for bad in ("cpu=0", "cpu=1.5", "cpu", "flood=0", "flood=x"):
        with pytest.raises(ValueError, match="impairment level"):
            parse_level(bad)


def test_busy_and_flood_processes_run_in_their_own_groups_and_are_killed(tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(10.0)
    port = rx.getsockname()[1]
    level = parse_level("cpu=2")
    level = type(level)("cpu 2 + flood", cpu=2, flood_hz=2000.0)
    with BesideTheFlight(level, port, tmp_path) as beside:
        pids = [p.pid for p in beside.procs]
        assert len(pids) == 3
        assert all(os.getpgid(pid) == pid for pid in pids)  # each leads its own process group
        got = [rx.recv(4096) for _ in range(50)]  # the flood arrives (waits for it, no sleep)
    rx.close()
    assert len(got) == 50 and any(d[:1] == b"\xfe" for d in got)  # a MAVLink 1 frame among the junk
    deadline = time.monotonic() + 10.0
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in pids)
    assert beside.flood is not None and beside.flood["sent"] >= 50
    assert json.loads((tmp_path / "flood.json").read_text())["rate_hz"] > 0


def test_the_group_is_killed_when_the_run_fails(tmp_path):
    level = type(parse_level("cpu=1"))("cpu 1", cpu=1)
    with pytest.raises(RuntimeError):
        with BesideTheFlight(level, 9, tmp_path) as beside:
            pid = beside.procs[0].pid
            raise RuntimeError("the flight failed")
    deadline = time.monotonic() + 10.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)


def _row(**kw):
    base = {"scenario": "a", "level": "none", "min_clearance_companion_m": 0.7, "min_clearance_after_m": None,
            "collided": False, "vehicle_failsafes": 0, "companion_watchdog": False, "companion_exit_code": 0,
            "infeasible_steps": 0, "dropped_up": 0, "dropped_down": 0, "goal_met": True, "mission_started": True,
            "setpoint_rate_hz": 248.0, "setpoint_rate_fraction": 0.992, "setpoint_gap_ms_max": 9.5,
            "latency_us_p99": 1500.0, "rt_priority": None}
    base.update(kw)
    return base


def test_an_aborted_flight_is_never_met_and_the_loop_figures_are_shown():
    from companion.lab import impair

    ok = _row()
    aborted = _row(companion_watchdog=True, companion_exit_code=7, goal_met=False,
                   companion_exit_reason="watchdog: telemetry stale: no ATTITUDE for 0.6 s")
    safe = _row(level="blackout 3 s", companion_watchdog=True, companion_exit_code=7, goal_met=True,
                companion_exit_reason="watchdog: telemetry stale")
    lines = format_table([ok, aborted, safe]).splitlines()
    assert "| met |" in lines[2] and "248 Hz (99 %) | 9.5 | - | 1.50" in lines[2]
    assert "NOT met" in lines[3] and "| met |" not in lines[3]
    assert "safe (failsafe first)" in lines[4] and "| met |" not in lines[4]
    agg = aggregate([ok, aborted])
    assert agg[0]["runs"] == 2 and agg[0]["watchdog_aborts"] == 1 and agg[0]["goal_met"] == 1
    assert "| 1/2 |" in format_aggregate(agg)
    assert impair.main(["--levels", "cpu=0"]) == 2


def test_the_answered_gap_is_read_from_the_step_log(tmp_path):
    from companion.lab.impair import _answered_gap_ms

    (tmp_path / "companion").mkdir()
    (tmp_path / "companion" / "steps.csv").write_text("t_s,time_boot_ms\n0,1000\n0.004,1004\n0.02,1020\n0.024,1024\n")
    assert _answered_gap_ms(tmp_path) == 16.0
    assert _answered_gap_ms(tmp_path / "missing") is None


def test_the_aggregate_tells_a_hit_while_the_companion_flew_from_one_in_the_hold_after_it():
    flew_into = _row(collided=True, first_collision_t_s=3.0, left_offboard_t_s=None, goal_met=False,
                     setpoint_rate_fraction=0.5, setpoint_gap_ms_max=40.0)
    hit_in_hold = _row(collided=True, first_collision_t_s=30.0, left_offboard_t_s=25.0, goal_met=False,
                       setpoint_rate_fraction=0.9, setpoint_gap_ms_max=20.0, estimator_reacquisitions=2,
                       backlog_drains=1)
    clean = _row(setpoint_rate_fraction=1.0, setpoint_gap_ms_max=10.0)
    a = aggregate([flew_into, hit_in_hold, clean])[0]
    assert a["collisions"] == 2 and a["collisions_companion"] == 1
    assert a["setpoint_rate_fraction_min"] == 0.5 and a["setpoint_rate_fraction_median"] == 0.9
    assert a["setpoint_gap_ms_median"] == 20.0 and a["setpoint_gap_ms_max"] == 40.0
    assert a["estimator_reacquisitions"] == 2 and a["backlog_drains"] == 1
    line = format_aggregate([a]).splitlines()[2]
    assert "| 1 / 2 |" in line and "| 50.0 % / 90.0 % |" in line and "| 20.0 / 40.0 |" in line and "| 2 / 1 |" in line
