"""``companion fly``'s summary counts the mission steps in which the position level's barrier acted
(cbf.position_barrier, docs/math.md "The position level's barrier"): summary.json's position_barrier_steps,
the per-step column of steps.csv it is summed from, and the row of the table ``companion fly`` prints.

Lockstep, seed 1, in-process (both sides in this process; the same FlightRunner and summary as the exec'd
``companion demo``): in (b) the barrier acts, in (a) it never does."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from companion.config import load_scenario
from companion.lab.demo import DemoOptions
from companion.lab.inproc import run_inprocess

ROOT = Path(__file__).resolve().parents[1]


def _fly(tmp_path, name):
    scen = ROOT / "config" / "scenarios" / f"{name}.yaml"
    out = tmp_path / name
    res = run_inprocess(DemoOptions(scenario_path=scen, out_dir=out, seed=1, plots=False), load_scenario(scen))
    assert res.companion_exit == 0 and res.vehicle_exit == 0
    with open(out / "companion" / "steps.csv") as fh:
        rows = list(csv.DictReader(fh))
    duration = load_scenario(scen).duration_s
    in_mission = [int(r["position_barrier"]) for r in rows if float(r["t_s"]) <= duration + 1e-9]
    table = re.search(r"position barrier steps\s+(\d+)", (out / "companion.log").read_text())
    return res.summary, in_mission, table


@pytest.mark.timeout(300)
def test_the_position_barrier_steps_of_b_are_counted(tmp_path):
    s, in_mission, table = _fly(tmp_path, "b")
    # 176 of 3143 mission steps on the companion's estimate (companion simulate, perfect information: 173 of 3141)
    assert s["position_barrier_steps"] == 176 and s["steps"] == 3143
    assert sum(in_mission) == 176 and set(in_mission) == {0, 1}
    assert table is not None and int(table.group(1)) == 176  # companion fly's table


@pytest.mark.timeout(300)
def test_the_position_barrier_never_acts_in_a(tmp_path):
    s, in_mission, table = _fly(tmp_path, "a")
    assert s["position_barrier_steps"] == 0 and s["steps"] == 3002
    assert sum(in_mission) == 0 and len(in_mission) == 3002
    assert table is not None and int(table.group(1)) == 0
