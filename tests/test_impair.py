"""The impairment campaign: level parsing, the goal rule, the take-over rule, and real flights through the relay.

Safety figures come from the vehicle's ground truth (truth.csv / truth_summary.json), never the estimate.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from companion.config import load_scenario
from companion.lab.demo import DemoOptions, run_demo
from companion.lab.impair import CampaignOptions, format_table, parse_level, run_level

ROOT = Path(__file__).resolve().parents[1]
SCEN_A = ROOT / "config" / "scenarios" / "a.yaml"


def test_levels_parse_to_relay_arguments_and_envelope():
    assert parse_level("loss=0.05").relay_args == ("--loss", "0.05")
    assert parse_level("delay=20").relay_args == ("--delay-ms", "20.0")
    assert parse_level("none").relay_args == ()
    b = parse_level("blackout=0.3")
    assert b.blackout_s == 0.3 and not b.nominal
    assert parse_level("restart").restart and not parse_level("restart").nominal
    assert parse_level("loss=0.2").nominal and not parse_level("loss=0.25").nominal
    assert parse_level("delay=20").nominal and not parse_level("delay=50").nominal
    for bad in ("loss=2", "delay=-1", "loss", "wobble=3", "blackout=x"):
        with pytest.raises(ValueError, match="impairment level"):
            parse_level(bad)


def test_table_marks_a_missed_goal():
    rows = [
        {"scenario": "a", "level": "loss 5 %", "min_clearance_m": 0.7, "min_clearance_companion_m": 0.7, "collided": False, "vehicle_failsafes": 0,
         "companion_watchdog": False, "companion_exit_code": 0, "infeasible_steps": 0, "dropped_up": 3, "dropped_down": 2, "goal_met": True},
        {"scenario": "a", "level": "delay 50 ms", "min_clearance_m": -0.1, "collided": True, "vehicle_failsafes": 1,
         "companion_watchdog": True, "companion_exit_code": 7, "companion_exit_reason": "watchdog: telemetry stale: no ATTITUDE",
         "infeasible_steps": 4, "dropped_up": 0, "dropped_down": 0, "goal_met": False},
    ]
    t = format_table(rows)
    lines = t.splitlines()
    assert len(lines) == 4
    assert "mission completed" in lines[2] and "| met |" in lines[2] and "NOT met" in lines[3]
    assert "vehicle offboard-loss x1, companion watchdog" in lines[3]
    assert "exit 7: telemetry stale" in lines[3]
    assert "| 0.700 / - |" in lines[2]


def test_truth_windows_split_at_leaving_offboard(tmp_path):
    from companion.lab.impair import truth_windows

    p = tmp_path / "truth.csv"
    rows = [(-0.1, "HOLD", 0.1), (0.0, "OFFBOARD", 2.0), (1.0, "OFFBOARD", 0.5), (2.0, "HOLD", 0.4),
            (3.0, "HOLD", -0.2), (4.0, "LAND", 1.0)]
    p.write_text("t_s,mode,clearance_m\n" + "".join(f"{t},{m},{c}\n" for t, m, c in rows))
    w = truth_windows(p, duration_s=10.0)
    assert w == {"first_collision_t_s": 3.0, "left_offboard_t_s": 2.0, "min_clearance_companion_m": 0.5,
                 "min_clearance_after_m": -0.2}
    # past the mission's duration counts as "after" even in OFFBOARD
    assert truth_windows(p, duration_s=0.5)["min_clearance_companion_m"] == 2.0


class _Link:
    """A stand-in for the link that records what the session would send."""

    def __init__(self):
        from companion.mavlink.link import LinkConfig, LinkCounters

        self.commands: list[tuple] = []
        self.counters = LinkCounters()
        self.config = LinkConfig("test", 1, 191, 1, 1)
        self.can_send = True

    def command_long(self, cmd, *p):
        self.commands.append((cmd, p))

    def send_setpoint(self, *a):
        pass

    def statustext(self, *a):
        pass

    def poll(self, timeout_s):
        return 0

    def close(self):
        pass


def test_take_over_of_an_armed_vehicle_never_arms_and_does_not_hold_the_estimate(tmp_path):
    from companion.config.companion import load_companion_config
    from companion.config.controller import load_controller_config
    from companion.control.controller import SequentialController
    from companion.mavlink.telemetry import VehicleHeartbeat
    from companion.runtime.flight import FlightRunner

    sc = load_scenario(SCEN_A)
    cfg = load_companion_config(ROOT / "config" / "companion.yaml")
    ccfg = load_controller_config(ROOT / "config" / "controller.yaml")
    ctrl = SequentialController(ccfg.model, ccfg, [o.barrier for o in sc.obstacles], True)
    r = FlightRunner(sc, cfg, ctrl, ccfg.model, tmp_path, wall_clock=lambda: 100.0)
    link = _Link()
    r.link = link
    r.session.link = link
    armed_hold = VehicleHeartbeat(0x81 | 0x80, (4 << 16) | (3 << 24), 4, True, 4, 3, 12, 2)
    assert armed_hold.hold and not armed_hold.offboard
    r.on_heartbeat(armed_hold, 100.0)
    assert r.ekf.held  # a fresh session assumes the bundled vehicle's held initial state
    r._take_over(armed_hold)
    assert r.took_over and not r.ekf.held
    assert link.commands == []  # in HOLD: nothing to command before the usual start-up
    assert not r._armed_by_us  # so no safe stop will ever disarm it


def _truth_rows(run_dir: Path) -> list[dict]:
    with open(run_dir / "vehicle" / "truth.csv", newline="") as fh:
        return [row for row in csv.DictReader(fh) if float(row["t_s"]) >= 0.0]


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_flight_through_the_relay_with_5_percent_loss_stays_safe(tmp_path):
    sc = load_scenario(SCEN_A)
    opts = CampaignOptions(scenario_path=SCEN_A, out_dir=tmp_path, seed=3, timeout_s=80)
    row = run_level(opts, sc, parse_level("loss=0.05"), tmp_path / "loss5")
    assert "error" not in row, row
    truth = json.loads((tmp_path / "loss5" / "vehicle" / "truth_summary.json").read_text())
    assert row["min_clearance_m"] == truth["min_clearance_m"] > 0.0
    assert not truth["collided"]
    assert row["goal_met"] == (row["companion_exit_code"] == 0)  # an aborted flight is never "met"
    # the loss really happened, in both directions, near the configured rate
    rel = json.loads((tmp_path / "loss5" / "relay.json").read_text())
    for d in ("vehicle_to_companion", "companion_to_vehicle"):
        st = rel[d]
        assert st["received"] > 1000
        assert 0.03 < st["dropped_loss"] / st["received"] < 0.07
    # Known bug (see test_mission_start_survives_a_lost_offboard_heartbeat): when the one HEARTBEAT that shows
    # OFFBOARD is lost (5 % here), the companion starts its mission up to 1 s late; it then aborts by its
    # watchdog (exit 7, vehicle to hold). Safety (above) must hold either way; the mission must either
    # complete cleanly or end in that documented failsafe, and which one happened is asserted.
    if row["companion_exit_code"] == 0:
        assert row["infeasible_steps"] == 0 and row["final_error_m"] < 0.05
    else:
        assert row["companion_exit_code"] == 7 and row["left_offboard_t_s"] is not None


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_mission_start_survives_a_lost_offboard_heartbeat(tmp_path):
    sc = load_scenario(SCEN_A)
    out = tmp_path / "lost-hb"
    res = run_demo(DemoOptions(scenario_path=SCEN_A, out_dir=out, realtime=True, seed=5, timeout_s=80,
                               relay_args=["--drop-offboard-heartbeats", "1", "--seed", "5"],
                               allow_companion_failure=True, linger_s=0.5), sc)
    assert res.relay is not None and res.relay["dropped_offboard_heartbeats"] == 1
    s = res.summary
    assert not s["collided"]
    assert s["exit_code"] == 0 and s["infeasible_steps"] == 0 and s["final_error_m"] < 0.05


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_companion_killed_mid_flight_is_replaced_without_disarming(tmp_path):
    # direct link (no relay hop): the restart alone is under test. The vehicle holds 30 s before it lands (3 s
    # by default): the new companion takes back a vehicle in its hold however long its start-up takes on a
    # loaded machine (6 s at load 9, when the vehicle was already landing: docs/robustness.md, the take-over
    # from AUTO.LAND, reaches the goal; the 0.28 m "miss" then was the final error read on the old clock)
    sc = load_scenario(SCEN_A)
    out = tmp_path / "restart"
    res = run_demo(DemoOptions(scenario_path=SCEN_A, out_dir=out, realtime=True, seed=4, timeout_s=80,
                               restart_at_s=2.0, linger_s=1.0,
                               extra_vehicle_args=["--set", "autopilot.failsafe_hold_s=30"]), sc)
    s = res.summary
    assert res.restart is not None and res.restart["killed_after_mission_start_s"] >= 2.0
    assert s["took_over_armed_vehicle"] is True and s["exit_code"] == 0
    truth = json.loads((out / "vehicle" / "truth_summary.json").read_text())
    assert not truth["collided"] and truth["min_clearance_m"] > 0.0
    assert truth["failsafes"] >= 1  # the vehicle noticed the dead companion (offboard loss: hold)
    rows = _truth_rows(out)
    assert all(r["armed"] == "1" for r in rows)  # never disarmed in the air
    modes = [r["mode"] for r in rows]
    first_hold = modes.index("HOLD")
    assert float(rows[first_hold]["t_s"]) > 2.0  # the kill, not something earlier, ended the first OFFBOARD
    assert "OFFBOARD" in modes[first_hold:]  # the new companion took the vehicle back
    # and flew it to the goal: the truth when its mission ended (the summary's final_error_m is that too, on the
    # new companion's mission clock: tests/test_demo_restart_metrics.py)
    last = max(i for i, m in enumerate(modes) if m == "OFFBOARD")
    goal = (sc.reference.x_m, sc.reference.y_m)
    assert math.hypot(float(rows[last]["x_m"]) - goal[0], float(rows[last]["y_m"]) - goal[1]) < 0.05


def test_cli_rejects_a_bad_level_and_a_bad_event_time(capsys):
    from companion.lab import impair as impair_cli
    from companion.exit_codes import ExitCode

    assert impair_cli.main(["--levels", "loss=3"]) == ExitCode.USAGE
    assert "loss='3'" in capsys.readouterr().err
    assert impair_cli.main(["--at", "-2"]) == ExitCode.USAGE
    assert "--at" in capsys.readouterr().err


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_20_ms_delay_each_way_is_measured_and_compensated(tmp_path):
    """Through the relay at 20 ms each way (real time) the companion measures a 40 ms round trip with TIMESYNC,
    flies each step on the state predicted 10 periods ahead, and completes (a) safely. Before the compensation
    the first manoeuvre went infeasible at t ≈ 0.8 s and the watchdog held (README, impairment table)."""
    sc = load_scenario(SCEN_A)
    # the relay (the network's stand-in) and the vehicle under SCHED_FIFO where the OS allows it (one line and
    # normal priority where not): on a loaded machine a starved relay adds its own delay to the 20 ms measured
    opts = CampaignOptions(scenario_path=SCEN_A, out_dir=tmp_path, seed=3, timeout_s=100, vehicle_rt_priority=10)
    row = run_level(opts, sc, parse_level("delay=20"), tmp_path / "d20")
    assert "error" not in row, row
    truth = json.loads((tmp_path / "d20" / "vehicle" / "truth_summary.json").read_text())
    assert not truth["collided"] and truth["min_clearance_m"] > 0.5
    assert row["companion_exit_code"] == 0 and row["infeasible_steps"] == 0 and row["final_error_m"] < 0.05
    comp = json.loads((tmp_path / "d20" / "companion" / "summary.json").read_text())["latency_compensation"]
    assert comp["round_trip_s_median"] == pytest.approx(0.040, abs=0.006)
    assert 9 <= comp["max_compensated_periods"] <= 11 and comp["round_trip_samples"] >= 20
