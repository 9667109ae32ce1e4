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


# ---- what the figures show (captured before they are closed)

import re

from companion.lab import plots as plots_mod

LONG_TITLE = "scenario (c) over MAVLink, vehicle ground truth"


@pytest.fixture
def captured(monkeypatch):
    """Each figure plot_run saves, as {file name: facts} (titles' extents measured after the layout)."""
    facts: dict[str, dict] = {}
    real_save = plots_mod._save

    def spy(fig, path, plt):
        fig.tight_layout()
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        w, h = fig.bbox.width, fig.bbox.height
        axes = []
        for ax in fig.axes:
            leg = ax.get_legend()
            axes.append({
                "legend": [tx.get_text() for tx in leg.get_texts()] if leg else [],
                "ylabel": ax.get_ylabel(), "xlabel": ax.get_xlabel(), "ylim": ax.get_ylim(),
                "title_extent": ax.title.get_window_extent(r) if ax.get_title() else None,
                "patches": list(ax.patches),
            })
        facts[path.name] = {"axes": axes, "size": (w, h)}
        return real_save(fig, path, plt)

    monkeypatch.setattr(plots_mod, "_save", spy)
    return facts


def _setpoint_trace(sc, n=300):
    t = np.linspace(0.0, sc.duration_s, n)
    state = np.zeros((n, 6))
    state[:, 0] = np.linspace(0.0, 6.0, n)
    state[:, 1] = 6.0 * np.sin(np.linspace(0.0, math.pi / 2, n))
    centers = {o.id: np.tile(np.array(o.center_m), (n, 1)) for o in sc.obstacles}
    return RunTrace(t, state, np.full(n, 9.81), np.zeros(n), centers)


def test_titles_fit_inside_their_figures(tmp_path, captured):
    for name in ("a.yaml", "c.yaml"):
        sc = load_scenario(ROOT / "config" / "scenarios" / name)
        tr = _setpoint_trace(sc) if name == "a.yaml" else _trace(sc)
        plot_run(sc, tr, tmp_path / name, max_thrust_n=40.0, max_moment_nm=20.0, title=LONG_TITLE)
        for fname, f in captured.items():
            w, _ = f["size"]
            for ax in f["axes"]:
                ext = ax["title_extent"]
                if ext is not None:
                    assert ext.x0 >= 0.0 and ext.x1 <= w, f"{name} {fname}: title {ext.x0:.0f}..{ext.x1:.0f} of {w:.0f} px"


def test_setpoint_path_has_no_reference_entry_and_draws_the_safe_set(tmp_path, captured):
    from matplotlib.patches import Circle

    sc = load_scenario(ROOT / "config" / "scenarios" / "a.yaml")
    plot_run(sc, _setpoint_trace(sc), tmp_path, max_thrust_n=40.0, max_moment_nm=20.0, title="t")
    ax = captured["path.png"]["axes"][0]
    assert "reference" not in ax["legend"] and "goal" in ax["legend"]
    assert all(label.strip() and not label.startswith("_") for label in ax["legend"])
    assert "g = 0: |r| = √β·b (β = 1.5)" in ax["legend"]
    dashed = [p for p in ax["patches"] if isinstance(p, Circle) and p.get_linestyle() == "--"]
    assert len(dashed) == 1
    assert dashed[0].radius == pytest.approx(math.sqrt(1.5) * 1.5) and tuple(dashed[0].center) == (3.0, 3.0)
    disk = [p for p in ax["patches"] if isinstance(p, Circle) and p.get_linestyle() != "--"]
    assert [p.radius for p in disk] == [1.5]


def test_tracking_path_keeps_its_reference_curve(tmp_path, captured):
    sc = load_scenario(ROOT / "config" / "scenarios" / "c.yaml")
    plot_run(sc, _trace(sc), tmp_path, max_thrust_n=40.0, max_moment_nm=20.0, title="t")
    legend = captured["path.png"]["axes"][0]["legend"]
    assert "reference" in legend and "g = 0: |r| = √β·b (β = 2)" in legend


def test_clearance_plot_shows_distance_and_h_per_obstacle(tmp_path, captured):
    sc = load_scenario(ROOT / "config" / "scenarios" / "c.yaml")
    plot_run(sc, _trace(sc), tmp_path, max_thrust_n=40.0, max_moment_nm=20.0, title="t")
    top, bottom = captured["clearance.png"]["axes"]
    assert top["ylabel"] == "clearance [m]" and top["legend"][0].startswith("mover (min ")
    assert bottom["ylabel"] == "ĥ [m²/s]"
    assert bottom["legend"] == ["ĥ mover (min +1)"]  # the trace's ĥ runs 5 → 1


def test_axis_labels_use_one_unit_style(tmp_path, captured):
    sc = load_scenario(ROOT / "config" / "scenarios" / "c.yaml")
    plot_run(sc, _trace(sc), tmp_path, max_thrust_n=40.0, max_moment_nm=20.0, title="t")
    labels = [lab for f in captured.values() for ax in f["axes"] for lab in (ax["xlabel"], ax["ylabel"]) if lab]
    assert labels
    for lab in labels:
        assert not re.search(r"\((m|s|N|N m|rad|m/s)\)", lab), lab
    assert "t [s]" in labels and "x [m]" in labels


def test_campaign_counts_axis_starts_at_zero_when_every_count_is_zero(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from companion.lab import campaign

    seen = {}
    real_savefig = plt.Figure.savefig

    def spy(fig, path, *a, **k):
        seen[pathlib.Path(path).name] = [(ax.get_ylim(), ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]
        return real_savefig(fig, path, *a, **k)

    monkeypatch.setattr(plt.Figure, "savefig", spy)
    rows = [{**{"index": i, "ok": True, "error": "", "min_clearance_m": 0.3 + 0.1 * i, "collided": False,
                "infeasible_steps": 0, "fallback_steps": 0, "unverified_steps": 0, "failsafes": 0,
                "final_error_m": 0.01}, **campaign.draw_run(1, i)} for i in range(4)]
    campaign.write_plots(tmp_path, rows, 0.0)
    (ylim, _, _), = seen["counts.png"]
    assert ylim[0] == 0.0 and ylim[1] >= 1.0
    for _, xl, yl in seen["clearance_vs_mismatch.png"] + seen["clearance_hist.png"]:
        assert "(m)" not in xl + yl and "(s)" not in xl + yl and "(N)" not in xl + yl


def test_demo_puts_the_companions_h_and_theta_c_on_the_truth_grid(tmp_path):
    from companion.lab.demo import companion_series_on

    steps = tmp_path / "steps.csv"
    # θ_c crosses ±π between the last two steps: unwrapped before interpolating (no sweep through 0)
    steps.write_text("t_s,h_disk,theta_c_rad\n0.0,1.0,3.0\n0.1,3.0,3.1\n0.2,2.0,-3.1\n")
    t = np.array([-0.05, 0.0, 0.05, 0.15, 0.2, 0.3])
    h, theta_c = companion_series_on(t, steps, ["disk", "absent"])
    assert list(h) == ["disk"]
    np.testing.assert_allclose(h["disk"], [np.nan, 1.0, 2.0, 2.5, 2.0, np.nan])
    wrapped_last = -3.1 + 2 * math.pi
    np.testing.assert_allclose(theta_c[1:5], [3.0, 3.05, (3.1 + wrapped_last) / 2, wrapped_last])
    assert np.isnan(theta_c[0]) and np.isnan(theta_c[5])
    assert companion_series_on(t, tmp_path / "missing.csv", ["disk"]) == (None, None)
