"""plot_run is data-only: it draws any trace (e.g. the vehicle's ground truth), and refuses bad shapes."""

import math
import pathlib

import numpy as np
import pytest

from companion.config.scenario import load_scenario
from companion.lab.plots import RunTrace, plot_run

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _trace(sc, n=400, with_optional=True):
    t = np.linspace(0.0, sc.duration_s, n)
    state = np.zeros((n, 6))
    state[:, 0] = 2.5 * np.cos(t)
    state[:, 1] = 2.5 * np.sin(t)
    state[:, 2] = 0.2 * np.sin(t)
    centers = {o.id: np.column_stack([2.5 * np.cos(0.5 * t + math.pi), 2.5 * np.sin(0.5 * t + math.pi)])
               for o in sc.obstacles}
    h = {o.id: np.linspace(5.0, 1.0, n) for o in sc.obstacles} if with_optional else None
    return RunTrace(t, state, np.full(n, 9.81), np.sin(t), centers, h=h,
                    theta_c_rad=state[:, 2] + 0.01 if with_optional else None)


@pytest.mark.parametrize("with_optional", [True, False])
def test_plot_run_writes_four_pngs(tmp_path, with_optional):
    sc = load_scenario(ROOT / "config" / "scenarios" / "c.yaml")
    files = plot_run(sc, _trace(sc, with_optional=with_optional), tmp_path, max_thrust_n=40.0, max_moment_nm=20.0,
                     title="truth")
    assert [f.name for f in files] == ["path.png", "inputs.png", "errors.png", "clearance.png"]
    for f in files:
        assert f.read_bytes()[:4] == b"\x89PNG" and f.stat().st_size > 5_000


def test_trace_shapes_are_checked():
    sc = load_scenario(ROOT / "config" / "scenarios" / "c.yaml")
    tr = _trace(sc, n=10)
    with pytest.raises(ValueError, match="inconsistent"):
        RunTrace(tr.t_s, tr.state[:5], tr.thrust_n, tr.moment_nm, tr.obstacle_centers_m)
    with pytest.raises(ValueError, match="mover"):
        RunTrace(tr.t_s, tr.state, tr.thrust_n, tr.moment_nm, {"mover": np.zeros((3, 2))})
