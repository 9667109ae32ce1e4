"""``--rt-priority N`` of sim-vehicle and of the relay (sim_vehicle/realtime.py), and impair running the
vehicle and the relay at the companion's priority (companion/lab/impair.py, vehicle_rt_args)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim_vehicle.testing import free_udp_port, run_trivial_client, start_vehicle

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(120)
def test_sim_vehicle_runs_under_sched_fifo_or_says_in_one_line_why_not(tmp_path):
    out = tmp_path / "veh"
    port = free_udp_port()
    proc = start_vehicle("config/scenarios/a.yaml", f"udpout:127.0.0.1:{port}", out, "--speedup", "2",
                         "--duration", "0.5", "--rt-priority", "1")
    try:
        run_trivial_client(port, max_wall_s=60.0)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    sched = json.loads((out / "truth_summary.json").read_text())["scheduling"]
    log = (out / "vehicle.log").read_text()
    if sched["refused"] is None:
        assert sched == {"policy": "SCHED_FIFO", "priority": 1, "refused": None}
        assert "sim-vehicle: running under SCHED_FIFO priority 1" in log
    else:
        assert sched["policy"] == "normal" and sched["priority"] == 0
        assert sum("real time refused: SCHED_FIFO priority 1" in ln for ln in log.splitlines()) == 1


def test_refused_real_time_is_one_warning_and_normal_scheduling():
    code = (
        "import os, resource, logging, sys\n"
        "from sim_vehicle.realtime import apply_rt_priority\n"
        "resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n"
        "if os.geteuid() == 0:\n"
        "    os.setgid(65534); os.setuid(65534)\n"
        "logging.basicConfig(level=logging.INFO, stream=sys.stdout, format='%(levelname)s %(message)s')\n"
        "st = apply_rt_priority(20, 'sim-vehicle', logging.getLogger('v'))\n"
        "print('STATUS', st['policy'], st['priority'], bool(st['refused']), os.sched_getscheduler(0) == os.SCHED_OTHER)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/", timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "STATUS normal 0 True True" in lines
    warn = [ln for ln in lines if ln.startswith("WARNING")]
    assert len(warn) == 1 and "sim-vehicle: real time refused: SCHED_FIFO priority 20" in warn[0]


@pytest.mark.parametrize("bad", ["0", "100", "x"])
def test_a_priority_out_of_range_is_a_usage_error(bad, capsys):
    from sim_vehicle.cli import main

    assert main(["--rt-priority", bad]) == 2
    assert "--rt-priority" in capsys.readouterr().err
    from sim_vehicle.relay import main as relay_main

    with pytest.raises(SystemExit) as exc:
        relay_main(["--listen", "1", "--forward", "2", "--rt-priority", bad])
    assert exc.value.code == 2


def test_impair_runs_vehicle_and_relay_at_the_companions_priority(tmp_path, monkeypatch):
    from companion.lab import impair
    from companion.config import load_scenario

    assert impair.vehicle_rt_args(None) == [] and impair.vehicle_rt_args(0) == []
    assert impair.vehicle_rt_args(50) == ["--rt-priority", "50"]
    seen = []

    def fake_run_demo(dopts, scenario):
        seen.append(dopts)
        raise impair.DemoError("not flown here")

    monkeypatch.setattr(impair, "run_demo", fake_run_demo)
    path = ROOT / "config" / "scenarios" / "a.yaml"
    sc = load_scenario(path)
    for rt in (None, 50):
        opts = impair.CampaignOptions(scenario_path=path, out_dir=tmp_path / f"rt{rt}", rt_priority=rt,
                                      min_rate_fraction=None)
        row = impair.run_level(opts, sc, impair.parse_level("cpu=1"), tmp_path / f"rt{rt}" / "run")
        assert row["goal_met"] is False and row["rt_priority"] == rt
    opts = impair.CampaignOptions(scenario_path=path, out_dir=tmp_path / "v", rt_priority=None, vehicle_rt_priority=40,
                                  min_rate_fraction=None)
    assert impair.run_level(opts, sc, impair.parse_level("none"), tmp_path / "v" / "run")["vehicle_rt_priority"] == 40
    off, on, vehicle_only = seen
    assert "--rt-priority" not in vehicle_only.extra_companion_args
    assert vehicle_only.extra_vehicle_args == ["--rt-priority", "40"] and "40" in vehicle_only.relay_args
    assert "--rt-priority" not in off.extra_companion_args + off.extra_vehicle_args + off.relay_args
    for args in (on.extra_companion_args, on.extra_vehicle_args, on.relay_args):
        i = args.index("--rt-priority")
        assert args[i + 1] == "50"
