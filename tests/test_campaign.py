"""companion campaign: seeded draws inside the envelope with a start the controller accepts; per-run YAMLs the
vehicle and controller loaders read back as drawn; summary figures from the rows; a few real flights through
the process pool and through a Dask LocalCluster (same draws, same table layout)."""

import csv
import io
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from companion.lab.campaign import (
    BASE_CONTROLLER,
    BASE_SCENARIO,
    BASE_VEHICLE,
    DEFAULT_ENVELOPE,
    Progress,
    controller_dict,
    draw_run,
    run_campaign,
    scenario_dict,
    summarise,
    vehicle_dict,
)
from companion.lab.campaign import main as cli_main
from companion.config.controller import load_controller_config
from companion.config.scenario import load_scenario
from companion.control.controller import SequentialController
from companion.control.reference import obstacle_state_from_scenario
from sim_vehicle.config import load_vehicle_config

ENV = DEFAULT_ENVELOPE


def _in(v, lo_hi):
    return lo_hi[0] <= v <= lo_hi[1]


def test_draws_are_seeded_per_index_and_inside_the_envelope():
    a = [draw_run(5, i) for i in range(8)]
    assert a == [draw_run(5, i) for i in range(8)]  # deterministic in (seed, index)
    assert draw_run(5, 3) == a[3]  # independent of which other indices are drawn
    assert draw_run(6, 0) != a[0]
    assert len({p["mass_scale"] for p in a}) == 8
    for p in a:
        assert _in(p["mass_scale"], ENV.mass_scale) and _in(p["inertia_scale"], ENV.inertia_scale)
        assert _in(p["thrust_scale"], ENV.thrust_scale) and _in(p["noise_scale"], ENV.noise_scale)
        assert _in(p["gust_std_n"], ENV.gust_std_n) and _in(p["delay_s"], ENV.delay_s)
        assert _in(p["radius_m"], ENV.radius_m)
        assert abs(p["obstacle_x_m"] - 3.0) <= ENV.obstacle_offset_m and abs(p["start_x_m"]) <= ENV.start_box_m
        assert abs(p["bias_x_m"]) <= ENV.position_bias_m and abs(p["bias_theta_rad"]) <= ENV.angle_bias_rad
        assert p["h0"] >= ENV.min_h0


def _h0_independently(tmp_path, p):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(scenario_dict(yaml.safe_load(BASE_SCENARIO.read_text()), p)))
    scen = load_scenario(path)
    cfg = load_controller_config(BASE_CONTROLLER)
    ctrl = SequentialController(cfg.model, cfg, [o.barrier for o in scen.obstacles])
    x0 = scen.initial_state.as_tuple()
    obs = [obstacle_state_from_scenario(o, 0.0) for o in scen.obstacles]
    ctrl.check_start(0.0, x0, obs)  # raises if the start were refused
    return scen, min(t.h for t in ctrl.barrier_terms(x0, obs))


def test_starts_are_resampled_until_the_controller_accepts_them(tmp_path):
    # a start box that reaches well into the disk: many draws are refused, the returned one is accepted
    env = replace(ENV, start_box_m=3.0, obstacle_offset_m=0.0, min_h0=1.0)
    draws = [draw_run(2, i, env) for i in range(12)]
    assert max(p["start_draws"] for p in draws) > 1  # resampling happened
    for p in draws:
        scen, h0 = _h0_independently(tmp_path, p)
        assert h0 == pytest.approx(p["h0"]) and h0 >= 1.0
        (ob,) = scen.obstacles
        assert math.hypot(p["start_x_m"] - ob.center_m[0], p["start_y_m"] - ob.center_m[1]) - ob.radius_m >= 0.3


def test_an_envelope_with_no_admissible_start_is_an_error_naming_the_run():
    env = replace(ENV, min_h0=1e9, max_draws=20)
    with pytest.raises(ValueError, match=r"run 4 \(seed 1\)"):
        draw_run(1, 4, env)


def test_per_run_yaml_files_read_back_as_drawn(tmp_path):
    p = draw_run(3, 1)
    vpath = tmp_path / "vehicle.yaml"
    vpath.write_text(yaml.safe_dump(vehicle_dict(yaml.safe_load(BASE_VEHICLE.read_text()), p)))
    v = load_vehicle_config(vpath)
    base = load_vehicle_config(BASE_VEHICLE)
    assert (v.mismatch.mass_scale, v.mismatch.inertia_scale, v.mismatch.thrust_scale) == (
        p["mass_scale"], p["inertia_scale"], p["thrust_scale"])
    assert v.actuator_delay_s == p["delay_s"] and v.wind.gust_std_n == p["gust_std_n"]
    assert v.sensors.position_noise_m == pytest.approx(base.sensors.position_noise_m * p["noise_scale"])
    assert v.sensors.angular_rate_noise_rad_s == pytest.approx(base.sensors.angular_rate_noise_rad_s * p["noise_scale"])
    assert v.sensors.position_bias_m == (p["bias_x_m"], p["bias_y_m"])
    cpath = tmp_path / "controller.yaml"
    cpath.write_text(yaml.safe_dump(controller_dict(yaml.safe_load(BASE_CONTROLLER.read_text()), 0.75)))
    cfg = load_controller_config(cpath)
    assert cfg.cbf.robust_margin == 0.75
    assert replace(cfg, cbf=replace(cfg.cbf, robust_margin=0.0)) == load_controller_config(BASE_CONTROLLER)
    scen, _ = _h0_independently(tmp_path, p)
    assert scen.initial_state.x_m == p["start_x_m"] and scen.obstacles[0].radius_m == p["radius_m"]


def _row(i, clear, collided=False, infeasible=0, fallback=0, failsafes=0, ok=True):
    return {"index": i, "ok": ok, "error": "" if ok else "DemoError: boom", "min_clearance_m": clear,
            "collided": collided, "infeasible_steps": infeasible, "fallback_steps": fallback,
            "unverified_steps": 0, "failsafes": failsafes, "final_error_m": 0.01}


def test_summary_counts_and_percentiles_from_the_rows():
    rows = [_row(i, 0.1 * i) for i in range(1, 20)]
    rows += [_row(20, -0.2, collided=True, infeasible=7, fallback=9, failsafes=1), _row(21, None, ok=False),
             _row(22, None)]  # 22: flew no mission (a companion that aborted before it): no clearance
    s = summarise(rows)
    assert s["runs_never_flew"] == [22]
    assert s["runs_ok"] == 21 and s["runs_failed"] == 1 and s["failed_runs"][0]["index"] == 21
    assert s["collisions"] == 1 and s["collided_runs"] == [20]
    assert s["min_clearance_m"]["min"] == pytest.approx(-0.2)
    assert s["min_clearance_m"]["median"] == pytest.approx(0.95)  # median of {-0.2, 0.1, ..., 1.9}
    assert s["min_clearance_m"]["p5"] == pytest.approx(-0.2 + 0.95 * 0.3)  # numpy's linear interpolation
    assert (s["infeasible_steps_total"], s["runs_with_infeasible_steps"]) == (7, 1)
    assert (s["fallback_steps_total"], s["failsafes_total"], s["runs_with_failsafe"]) == (9, 1, 1)


def test_plots_are_written_when_a_run_has_no_clearance(tmp_path):
    from companion.lab.campaign import write_plots

    rows = [{**_row(i, 0.2 + 0.1 * i), **draw_run(1, i)} for i in range(3)] + [{**_row(3, None), **draw_run(1, 3)}]
    paths = write_plots(tmp_path, rows, 0.0)
    assert [p.name for p in paths] == ["clearance_hist.png", "clearance_vs_mismatch.png", "counts.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_progress_bar_counts_runs_collisions_and_errors():
    buf = io.StringIO()
    bar = Progress(4, buf, width=8)
    bar.update({"ok": True, "collided": False})
    bar.update({"ok": True, "collided": True})
    bar.update({"ok": False, "collided": None})
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[-1].startswith("[######..] 3/4") and "collisions 1 errors 1" in lines[-1]


def test_cli_refuses_bad_arguments(tmp_path, capsys):
    assert cli_main(["--runs", "0", "--out", str(tmp_path)]) == 2
    assert cli_main(["--runs", "2", "--margin", "-1", "--out", str(tmp_path)]) == 2
    assert cli_main(["--runs", "2", "--workers", "0", "--out", str(tmp_path)]) == 2
    assert "--margin -1.0: must be finite and >= 0" in capsys.readouterr().err
    assert not (tmp_path / "runs.csv").exists()


def _check_outputs(out: Path, n: int, seed: int, margin: float) -> list[dict]:
    with open(out / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == list(range(n))
    s = json.loads((out / "campaign_summary.json").read_text())
    assert s["runs"] == n and s["margin"] == margin and s["runs_ok"] == n, s["failed_runs"]
    for r in rows:
        i = int(r["index"])
        assert float(r["mass_scale"]) == pytest.approx(draw_run(seed, i)["mass_scale"], rel=1e-12)
        run = out / "runs" / f"{i:04d}"
        truth = json.loads((run / "flight" / "vehicle" / "truth_summary.json").read_text())
        assert float(r["min_clearance_m"]) == pytest.approx(truth["min_clearance_m"], rel=1e-12)
        assert r["collided"] == str(truth["collided"])
        assert yaml.safe_load((run / "controller.yaml").read_text())["cbf"]["robust_margin"] == margin
        # a flight the companion's watchdog ended (exit 7, wall-clock timeouts on a loaded machine) is a result
        assert r["exit_reason"] and r["aborted"] == str(int(r["companion_exit_code"]) != 0)
        assert r["companion_exit_code"] in ("0", "7"), r["exit_reason"]
    clear = sorted(float(r["min_clearance_m"]) for r in rows)
    assert s["min_clearance_m"]["min"] == pytest.approx(clear[0])
    assert s["collisions"] == sum(r["collided"] == "True" for r in rows)
    for name in ("clearance_hist.png", "clearance_vs_mismatch.png", "counts.png"):
        assert (out / "plots" / name).stat().st_size > 1000
    return rows


@pytest.mark.timeout(240)
def test_a_small_campaign_through_the_process_pool(tmp_path):
    buf = io.StringIO()
    run_campaign(tmp_path, 2, seed=11, margin=0.5, workers=2, progress_stream=buf)
    _check_outputs(tmp_path, 2, 11, 0.5)
    assert "2/2" in buf.getvalue().splitlines()[-1]


@pytest.mark.timeout(300)
def test_the_same_campaign_through_a_dask_local_cluster(tmp_path):
    pytest.importorskip("dask.distributed", reason="dask[distributed] is not installed (pip install -e '.[distributed]')")
    s = run_campaign(tmp_path, 2, seed=11, margin=0.5, workers=2, cluster="local", progress_stream=io.StringIO())
    assert s["engine"]["engine"] == "dask" and s["engine"]["workers"] == 2
    _check_outputs(tmp_path, 2, 11, 0.5)


@pytest.mark.timeout(240)
def test_a_time_budget_stops_starting_runs_and_keeps_the_finished_ones(tmp_path):
    s = run_campaign(tmp_path, 4, seed=3, workers=1, time_budget_s=0.01, progress_stream=io.StringIO())
    # the first run always starts and finishes; none starts after the budget
    assert s["runs"] == 1 and s["runs_requested"] == 4
    _check_outputs(tmp_path, 1, 3, 0.0)
    assert not (tmp_path / "runs" / "0003").exists()


@pytest.mark.timeout(600)
def test_an_interrupted_campaign_resumes_where_it_stopped(tmp_path):
    # the first call stops starting runs at once: run 0 finishes, run 1 is never flown (as if killed)
    s1 = run_campaign(tmp_path, 2, seed=3, workers=1, time_budget_s=0.01, progress_stream=io.StringIO())
    assert s1["runs"] == 1
    first = json.loads((tmp_path / "runs.jsonl").read_text().splitlines()[1])
    # a torn line (the one being written when the process died) is ignored on resume
    with open(tmp_path / "runs.jsonl", "a") as fh:
        fh.write('{"index": 1, "ok": tr')
    with pytest.raises(ValueError, match="--resume"):
        run_campaign(tmp_path, 2, seed=3, workers=1, progress_stream=io.StringIO())
    with pytest.raises(ValueError, match="margin"):
        run_campaign(tmp_path, 2, seed=3, margin=0.5, workers=1, resume=True, progress_stream=io.StringIO())
    buf = io.StringIO()
    s2 = run_campaign(tmp_path, 2, seed=3, workers=1, resume=True, progress_stream=buf)
    assert s2["runs"] == 2 and s2["runs_resumed"] == 1 and s2["runs_flown_now"] == 1
    assert "2/2" in buf.getvalue().splitlines()[-1]
    rows = _check_outputs(tmp_path, 2, 3, 0.0)
    # run 0 was not flown again: its row is the one written by the first call
    assert float(rows[0]["min_clearance_m"]) == first["min_clearance_m"]
    assert float(rows[0]["wall_time_s"]) == first["wall_time_s"]
    # and a third call with everything done flies nothing
    s3 = run_campaign(tmp_path, 2, seed=3, workers=1, resume=True, progress_stream=io.StringIO())
    assert s3["runs_flown_now"] == 0 and s3["runs"] == 2


def test_cli_refuses_to_overwrite_a_results_file(tmp_path, capsys):
    (tmp_path / "runs.jsonl").write_text(json.dumps({"campaign": {"seed": 1}}) + "\n" + json.dumps({"index": 0}) + "\n")
    assert cli_main(["--runs", "2", "--out", str(tmp_path)]) == 2
    assert "already holds 1 finished runs" in capsys.readouterr().err
