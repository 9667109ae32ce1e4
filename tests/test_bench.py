"""The benchmark command's behaviour (its figures are measured by `companion bench`, never asserted here)."""

import json

import pytest

from companion.lab import bench
from companion.lab import bench as bench_cli


def test_controller_and_ekf_sections_report_the_documented_keys():
    r = bench.bench_controller(ks=(1, 3), growth_ks=(1, 4), n_states=40)
    assert set(r["controller_step_us"]) == {"1", "3"}
    for s in r["controller_step_us"].values():
        assert s["median"] > 0 and s["p99"] >= s["median"] and s["steps"] == 40
    assert set(r["controller_growth_us"]) == set(bench.LAYOUTS)
    e = bench.bench_ekf(n=50)["ekf_step_us"]
    assert e["n"] == 50 and e["p99"] >= e["median"] > 0


def test_synthetic_layouts_start_outside_every_disk():
    for layout in bench.LAYOUTS:
        obstacles, barriers, states = bench._synthetic_case(16, layout, 50, 0)
        for x in states:
            for o in obstacles:
                d = ((x[0] - o.center_m[0]) ** 2 + (x[1] - o.center_m[1]) ** 2) ** 0.5
                assert d > o.radius_m


@pytest.mark.timeout(120)
def test_qp_section_compares_backends_on_the_same_problems():
    r = bench.bench_qp(max_problems=60, cvxpy_problems=5)
    be = r["qp_backends"]
    assert be["daqp"]["problems"] == be["osqp"]["problems"] == 60
    for name in ("daqp", "osqp"):
        assert be[name]["unsolved"] == 0 and be[name]["max_residual"] <= 1e-9
    assert r["qp_default_backend"] in be


def test_cli_writes_json_and_prints_a_table(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default --out, runs/bench, is relative to the working directory
    out = tmp_path / "b.json"
    assert bench_cli.main(["--quick", "--skip", "qp", "--skip", "loop", "--skip", "sim", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert "controller_step_us" in data and "ekf_step_us" in data and "machine" in data
    text = capsys.readouterr().out
    assert "| k = 64 |" in text and "EKF step" in text
    # without --out the record still goes to OUT/summary.json, as every command's (default OUT: runs/bench)
    assert json.loads((tmp_path / "runs" / "bench" / "summary.json").read_text()) == data


def test_ekf_section_compares_the_two_update_paths_on_the_same_samples():
    r = bench.bench_ekf(n=60)
    assert set(r["ekf_updates_us"]) == set(r["ekf_prepare_us"]) == {"filterpy", "precomputed"}
    for s in (*r["ekf_updates_us"].values(), *r["ekf_prepare_us"].values()):
        assert s["n"] == 60 and s["p99"] >= s["median"] > 0
    assert r["ekf_precomputed_share"] > 0.95  # the precomputed row really times the precomputed path
    assert r["ekf_updates_filterpy_over_precomputed"] > 0


def test_filterpy_comparison_row_selects_filterpys_update_in_the_child(tmp_path):
    import subprocess
    import sys

    code = ("import sys; " + bench._FILTERPY_PATH + "from companion.estimation.ekf import EkfConfig, PlanarEKF; "
            "print(PlanarEKF(EkfConfig(1.0, 0.25, 9.81)).fast_updates)")
    out = subprocess.run([sys.executable, "-c", code], cwd=bench.REPO_ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
    assert bench._py("companion.cli", bench._FILTERPY_PATH)[2].startswith("import sys; " + bench._FILTERPY_PATH)


def test_latency_table_has_a_row_per_mode_and_path():
    row = {"median": 500.0, "p99": 900.0, "late_steps": 1, "steps": 100, "late_fraction": 0.01, "spin_s": 0.0}
    r = {"machine": {}, "date": "today", "latency_modes": {
        m: {"precomputed": row, "filterpy": None if m == "spin" else row, "echo": {"median": 200.0, "p99": 400.0},
            "spin_s": 0.0 if m == "realtime" else 0.005, "precomputed_over_echo": 2.5,
            "filterpy_over_precomputed": 1.2} for m in bench.LATENCY_MODES},
        "loop": {"250": {"late_steps": 1, "steps": 100, "late_fraction": 0.01, "latency_us_median": 500.0,
                         "latency_us_p99": 900.0}}}
    text = bench_cli.format_table(r)
    assert text.count("precomputed gains (default) | 500.0 | 900.0 | 1 / 100 |") == 3
    assert text.count("filterpy update path | 500.0 |") == 2
    assert "busy-polling (link.spin_s = 0.005): companion, filterpy update path | failed |" in text
    assert text.count("bare pymavlink echo (floor) | 200.0 | 400.0 |") == 3
    assert "lockstep, busy-polling" in text and "| 250 Hz | 1 / 100 |" in text


def test_cli_out_writes_summary_json_and_the_table(tmp_path, capsys):
    """One reporting style: --out DIR holds DIR/summary.json (the figures) and DIR/table.md (what was printed)."""
    out = tmp_path / "bench"
    assert bench_cli.main(["--quick", "--skip", "qp", "--skip", "loop", "--skip", "sim", "--out", str(out)]) == 0
    data = json.loads((out / "summary.json").read_text())
    assert "controller_step_us" in data and "ekf_step_us" in data
    captured = capsys.readouterr()
    table = (out / "table.md").read_text().strip()
    assert table and table in captured.out and "EKF step" in table
    # a progress line per section on stderr, as each starts and ends (controller and ekf here)
    assert "[1/2] controller ..." in captured.err and "[2/2] ekf done in" in captured.err
