"""One reporting style for every command (issue 17): exit codes in every ``--help`` and in the README, Ctrl-C ends
every command with 130, option names that mean one thing across the two programs (``--config``, ``--seed``),
a short human table on stdout plus OUT/summary.json, progress lines on stderr, and the console log in OUT."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from companion import cli as companion_cli
from companion.exit_codes import ExitCode

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "config" / "scenarios"

# the codes each command can end with (its code paths; 130: Ctrl-C, by its own handler or companion.cli's)
EXPECTED_CODES = {
    "simulate": {0, 1, 2, 3, 130},
    "fly": {0, 1, 2, 3, 4, 5, 6, 7, 8, 130, 143},
    "demo": {0, 1, 2, 3, 4, 5, 6, 7, 8, 130, 143},
    "bench": {0, 1, 2, 130},
    "impair": {0, 1, 2, 3, 130},
    "campaign": {0, 1, 2, 3, 130},
    "fuzz": {0, 1, 2, 8, 130},
}


def _help(argv: list[str], main=companion_cli.main, capsys=None) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    return capsys.readouterr().out


def _listed_codes(text: str) -> set[int]:
    """The codes of an argparse epilog made by companion.exit_codes.help_epilog ('exit codes:' then '  N  ...')."""
    assert "exit codes:" in text, text[-800:]
    tail = text.split("exit codes:", 1)[1]
    return {int(m) for m in re.findall(r"^\s{2,}(\d{1,3})  ", tail, flags=re.M)}


@pytest.mark.parametrize("command", sorted(EXPECTED_CODES))
def test_every_command_lists_its_exit_codes_in_help(command, capsys):
    assert _listed_codes(_help([command, "--help"], capsys=capsys)) == EXPECTED_CODES[command]


def test_sim_vehicle_lists_its_exit_codes_and_the_readme_lists_every_code(capsys):
    from sim_vehicle.cli import main as vehicle_main

    rc = vehicle_main(["--help"])  # sim-vehicle's main returns argparse's code
    assert rc == 0
    vehicle_codes = _listed_codes(capsys.readouterr().out)
    assert vehicle_codes == {0, 1, 2, 3, 8}
    top = companion_cli._usage()
    readme = (ROOT / "README.md").read_text()
    table = readme.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    readme_codes = {int(c) for row in re.findall(r"^\| ([\d /]+) \|", table, flags=re.M) for c in row.split("/")}
    every = set().union(*EXPECTED_CODES.values(), vehicle_codes)
    assert every <= readme_codes, every - readme_codes
    for code in every:
        assert re.search(rf"\b{code}\b", top.split("exit codes", 1)[1]), (code, top)


@pytest.fixture
def interrupted(monkeypatch):
    def _raise(*_a, **_k):
        raise KeyboardInterrupt

    return lambda module, name: monkeypatch.setattr(module, name, _raise)


def test_ctrl_c_ends_simulate_with_130_and_one_line(tmp_path, capsys, interrupted):
    from companion.lab import simulate

    interrupted(simulate, "run_scenario")
    rc = companion_cli.main(["simulate", "--scenario", str(SCEN / "a.yaml"), "--out", str(tmp_path / "o")])
    assert rc == ExitCode.INTERRUPTED
    err = capsys.readouterr().err
    assert "companion simulate: interrupted (SIGINT)" in err and "Traceback" not in err


def test_ctrl_c_ends_impair_with_130(tmp_path, capsys, interrupted):
    from companion.lab import impair

    interrupted(impair, "run_campaign")
    rc = companion_cli.main(["impair", "--levels", "none", "--out", str(tmp_path / "o")])
    assert rc == ExitCode.INTERRUPTED
    assert "interrupted (SIGINT)" in capsys.readouterr().err


def test_simulate_takes_the_controller_file_as_fly_does(tmp_path, capsys):
    # --config is the companion file in fly and demo: simulate, which reads only the controller file, refuses it
    for opt in (["--config", str(ROOT / "config" / "controller.yaml")], ["--set", "cbf.gamma_b=2"]):
        rc = companion_cli.main(["simulate", "--scenario", str(SCEN / "a.yaml"), "--out", str(tmp_path / "o"), *opt])
        assert rc == ExitCode.USAGE
        err = capsys.readouterr().err
        assert opt[0] in err and "--controller-config" in err and "--set-controller" in err
    assert not (tmp_path / "o").exists()
    text = _help(["simulate", "--help"], capsys=capsys)
    assert "--controller-config" in text and "--set-controller" in text and "--config " not in text


def test_every_seed_option_defaults_to_the_demo_s_seed():
    from companion.lab import campaign, demo, impair
    from companion.lab.fuzz import runner as fuzz
    from sim_vehicle.cli import build_parser as vehicle_parser

    defaults = {
        "demo": demo.build_parser().parse_args([]).seed,
        "impair": impair.build_parser().parse_args([]).seed,
        "campaign": campaign.build_parser().parse_args(["--runs", "1", "--out", "x"]).seed,
        "fuzz": fuzz._parser().parse_args(["--target", "vehicle"]).seed,
        "sim-vehicle": vehicle_parser().parse_args([]).seed,
    }
    assert set(defaults.values()) == {1}, defaults


def test_simulate_prints_progress_lines_and_a_table(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "companion", "simulate", "--scenario", str(SCEN / "a.yaml"), "--out",
                           str(tmp_path / "o"), "--no-plots"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    err = [ln for ln in proc.stderr.splitlines() if ln.startswith("companion simulate: ")]
    assert len(err) == 2 and "flying scenario (a) in process" in err[0] and "3000 control steps" in err[0]
    assert err[1].startswith("companion simulate: flown in ") and "writing steps.csv, summary.json" in err[1]
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert f"min clearance                        {s['min_clearance_m']:.4g} m" in proc.stdout


def test_campaign_prints_a_short_table():
    from companion.lab.campaign import format_table

    s = {"runs": 4, "runs_requested": 5, "margin": 0.2, "seed": 1, "engine": {"engine": "process pool"},
         "runs_ok": 3, "runs_failed": 1, "collisions": 0, "min_clearance_m": {"min": 0.41, "p5": 0.45, "median": 0.7,
                                                                             "max": 0.9},
         "infeasible_steps_total": 2, "runs_with_infeasible_steps": 1, "fallback_steps_total": 0, "failsafes_total": 0,
         "runs_flown_now": 4, "runs_resumed": 0, "wall_time_s": 40.2, "wall_time_per_run_s": 10.05}
    lines = format_table(s).splitlines()
    assert lines[0] == "campaign: 4 of 5 runs, margin 0.2, seed 1, process pool"
    assert len(lines) == 9 and all(len(ln) <= 80 for ln in lines)
    assert re.match(r"  flew / failed to fly +3 / 1$", lines[1])
    assert re.match(r"  min clearance \(truth\), min/p5/median +0.41 / 0.45 / 0.7 m$", lines[3])
    assert all(ln[38] == " " and ln[39] != " " for ln in lines[1:])  # every value in the one column of the tables


def test_impair_prints_one_short_line_per_run():
    from companion.lab.impair import format_short

    rows = [
        {"scenario": "a", "level": "loss 5 %", "min_clearance_companion_m": 0.7, "collided": False,
         "vehicle_failsafes": 0, "companion_watchdog": False, "companion_exit_code": 0, "goal_met": True},
        {"scenario": "a", "level": "delay 50 ms", "min_clearance_companion_m": None, "collided": True,
         "vehicle_failsafes": 1, "companion_watchdog": True, "companion_exit_code": 7, "goal_met": False},
        {"scenario": "c", "level": "restart", "error": "vehicle exited early with code 1", "goal_met": False},
    ]
    lines = format_short(rows).splitlines()
    assert lines[0] == "impair: 3 runs, 1 met the goal" and len(lines) == 5
    assert all(len(ln) <= 120 for ln in lines)
    assert "0.700 m" in lines[2] and lines[2].rstrip().endswith("met") and " no " in lines[2]
    assert "vehicle x1, watchdog" in lines[3] and lines[3].rstrip().endswith("NOT met")
    assert "run failed: vehicle exited early" in lines[4]


def test_sim_vehicle_table_and_summary_json(tmp_path):
    from sim_vehicle.cli import format_table, write_summary_json

    s = {"scenario": "a", "autopilot": "px4", "time_mode": "lockstep", "exit_reason": "SIGTERM",
         "min_clearance_m": 0.77644, "collided": False, "duration_s": 12.0, "accepted_setpoints": 3257,
         "rejected_setpoints": 0, "bad_frames": 0, "failsafes": 0, "lockstep_timeouts": 0, "final_mode": "HOLD",
         "realtime_factor": float("nan")}
    lines = format_table(s).splitlines()
    assert lines[0] == "sim-vehicle, scenario (a), px4, lockstep: stopped (SIGTERM)"
    assert re.match(r"  min clearance \(truth\) +0.7764 m$", lines[1])
    assert re.match(r"  real-time factor +-$", lines[-1])
    assert json.loads(write_summary_json(tmp_path, s).read_text())["accepted_setpoints"] == 3257


@pytest.mark.xdist_group("lockstep_a")
def test_demo_keeps_its_console_log_and_the_vehicle_its_summary(lockstep_a):
    out, res = lockstep_a.cli(1)
    console = (out / "console.log").read_text()
    # the demo's own progress lines (what it printed on stderr) and its table (stdout), in OUT/console.log
    for text in ("companion demo: companion and vehicle started (lockstep", "companion demo: mission start",
                 "companion demo: companion ended (exit 0)", "min clearance (truth)", f"summary: {out / 'summary.json'}"):
        assert text in console, (text, console)
    assert f"{res.summary['min_clearance_m']:.4g} m" in console
    vdir = out / "vehicle"
    truth = json.loads((vdir / "truth_summary.json").read_text())
    assert json.loads((vdir / "summary.json").read_text()) == json.loads(json.dumps(truth, default=str))
    vlog = (out / "vehicle.log").read_text()
    assert "sim-vehicle, scenario (a), px4, lockstep: stopped (SIGTERM)" in vlog
    assert re.search(rf"accepted setpoints +{truth['accepted_setpoints']}\n", vlog)


def test_fuzz_prints_progress_lines(tmp_path):
    # the vehicle target: flown by a trivial client without watchdogs, so that a loaded machine cannot end the
    # run before the stages this test reads (the companion target prints the same kind of lines)
    proc = subprocess.run([sys.executable, "-m", "companion", "fuzz", "--target", "vehicle", "--frames", "200",
                           "--out", str(tmp_path / "f")], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    err = [ln for ln in proc.stderr.splitlines() if ln.startswith("companion fuzz: ")]
    stages = ["fuzzing the vehicle with 200 frames (seed 1)", "vehicle started (lockstep, sending to a trivial client",
              "flying; sending 200 fuzz frames to the vehicle's socket", "sent in ",
              "vehicle exit 0; checking its counters and ground truth"]
    assert len(err) == len(stages) and all(s in ln for s, ln in zip(stages, err)), err
    assert "fuzz vehicle, seed 1" in proc.stdout and (tmp_path / "f" / "summary.json").exists()


def test_impair_main_prints_the_short_table_and_writes_summary_json(tmp_path, monkeypatch, capsys):
    from companion.lab import impair

    row = {"scenario": "a", "level": "none", "min_clearance_companion_m": 0.77, "collided": False,
           "vehicle_failsafes": 0, "companion_watchdog": False, "companion_exit_code": 0, "goal_met": True,
           "infeasible_steps": 0}
    monkeypatch.setattr(impair, "run_campaign", lambda opts, scenario: [dict(row)])  # no real-time flight here
    assert impair.main(["--levels", "none", "--out", str(tmp_path / "o")]) == ExitCode.OK
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "impair: 1 run, 1 met the goal" and out[2].split()[:3] == ["(a)", "none", "0.770"]
    assert out[3] == f"  summary: {tmp_path / 'o' / 'summary.json'}" and len(out) == 5
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["rows"][0]["level"] == "none"
    assert "| (a) | none |" in (tmp_path / "o" / "impair.md").read_text()  # the full tables, in the file
