"""Plots like the paper's Figs. 3–7, as PNG files (matplotlib, Agg backend), from data only.

``plot_run(scenario, trace, out_dir, *, max_thrust_n, max_moment_nm, title)`` is the entry point; the
simulator passes its physics-grid trace, the demo the vehicle's ground truth. The reference is recomputed
from the scenario. Files: ``path.png`` (x–y path, reference curve (none for a setpoint: the goal is marked),
obstacles with the barrier's safe-set boundary √β·b (g = 0) dashed, attitude snapshots; moving obstacles as snapshots
coloured by time), ``inputs.png`` (F and M with their limits), ``errors.png`` (position errors, and the angle
error if θ_c is given), ``clearance.png`` (distance to each physical disk and, below it, ĥ per obstacle if
given, as the paper plots the barrier). Units in square brackets; titles on two lines (the run, then the plot)
so that they fit the figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

import numpy as np

if TYPE_CHECKING:
    from companion.config.scenario import Scenario


@dataclass
class RunTrace:
    """One run sampled on a common time grid (N points). Optional series may be None."""

    t_s: np.ndarray  # (N,)
    state: np.ndarray  # (N, 6): x, y, θ, ẋ, ẏ, θ̇
    thrust_n: np.ndarray  # (N,)
    moment_nm: np.ndarray  # (N,)
    obstacle_centers_m: Mapping[str, np.ndarray]  # id -> (N, 2)
    h: Mapping[str, np.ndarray] | None = None  # id -> (N,) ĥ
    theta_c_rad: np.ndarray | None = None  # (N,)

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if self.state.shape != (n, 6) or self.thrust_n.shape != (n,) or self.moment_nm.shape != (n,):
            raise ValueError(f"RunTrace: inconsistent shapes: t {self.t_s.shape}, state {self.state.shape}, "
                             f"thrust {self.thrust_n.shape}, moment {self.moment_nm.shape}")
        for k, v in self.obstacle_centers_m.items():
            if v.shape != (n, 2):
                raise ValueError(f"RunTrace: obstacle_centers_m[{k!r}] has shape {v.shape}, expected ({n}, 2)")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _reference_xy(scenario: "Scenario", t_s: np.ndarray) -> np.ndarray:
    from companion.control.reference import reference_from_scenario

    ref = reference_from_scenario(scenario.reference)
    return np.array([ref.sample(float(t)).position_m for t in t_s])


def _two_line_title(title: str, what: str) -> str:
    return f"{title}\n{what}" if title else what


def plot_run(
    scenario: "Scenario",
    trace: RunTrace,
    out_dir: str | Path,
    *,
    max_thrust_n: float,
    max_moment_nm: float,
    title: str = "",
    snapshot_period_s: float | None = None,
) -> list[Path]:
    """The run's four figures (path, inputs, errors, clearance) as PNG files in ``out_dir``; returns their paths."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = trace.t_s
    ref = _reference_xy(scenario, t)
    radii = {o.id: o.radius_m for o in scenario.obstacles}
    t_end = float(t[-1]) if len(t) else 1.0
    if snapshot_period_s is None:  # about 25 attitude snapshots per run, at least 0.25 s apart
        snapshot_period_s = max(0.25, (t_end - float(t[0])) / 25.0) if len(t) else 1.0
    return [
        _plot_path(plt, scenario, trace, ref, out, title, snapshot_period_s),
        _plot_inputs(plt, trace, out, title, max_thrust_n, max_moment_nm),
        _plot_errors(plt, trace, ref, out, title),
        _plot_clearance(plt, trace, radii, out, title),
    ]


def _plot_path(plt, scenario: "Scenario", trace: RunTrace, ref: np.ndarray, out: Path, title: str,
               snapshot_period_s: float) -> Path:
    """The path in the plane: reference, obstacles (moving ones in time colours), attitude snapshots."""
    from matplotlib.patches import Circle

    t = trace.t_s
    X = trace.state
    radii = {o.id: o.radius_m for o in scenario.obstacles}
    kinds = {o.id: o.kind for o in scenario.obstacles}
    cmap = plt.get_cmap("viridis")
    t_end = float(t[-1]) if len(t) else 1.0
    snap_idx = _snapshot_indices(t, snapshot_period_s)
    is_setpoint = getattr(scenario.reference, "type", "") == "setpoint"
    betas = {o.id: float(o.barrier.beta) for o in scenario.obstacles}
    fig, ax = plt.subplots(figsize=(7.5, 7))
    if not is_setpoint:  # a setpoint's "curve" is one point: the goal marker below stands for it
        ax.plot(ref[:, 0], ref[:, 1], "--", color="0.5", lw=1.0, label="reference")
    ax.plot(X[:, 0], X[:, 1], "-", color="C0", lw=1.5, label="path")
    one_beta = len(set(betas.values())) == 1
    # g = |r|² − βb² = 0: the plain barrier's boundary; ĝ = g − σ(s) lets the path inside it by up to σ's bound
    safe_label = "g = 0: |r| = √β·b" + (f" (β = {next(iter(betas.values())):g})" if one_beta else "")
    for oid, c in trace.obstacle_centers_m.items():
        r = radii.get(oid, 0.0)
        ax.add_patch(Circle((c[0, 0], c[0, 1]), math.sqrt(betas.get(oid, 1.0)) * r, fill=False, color="C3", ls="--", lw=1.0,
                            label=safe_label))
        safe_label = "_nolegend_"
        if kinds.get(oid) == "moving":
            mov_idx = _snapshot_indices(t, max(snapshot_period_s * 2, t_end / 12))
            for i in mov_idx:
                col = cmap(t[i] / t_end if t_end > 0 else 0.0)
                ax.add_patch(Circle((c[i, 0], c[i, 1]), r, fill=False, color=col, lw=1.0))
                ax.plot(X[i, 0], X[i, 1], "o", color=col, ms=4)
            ax.add_patch(Circle((c[0, 0], c[0, 1]), r, fill=True, color=cmap(0.0), alpha=0.25, label=f"{oid} (t=0)"))
        else:
            ax.add_patch(Circle((c[0, 0], c[0, 1]), r, color="C3", alpha=0.35, label=oid))
    arm = 0.25
    for i in snap_idx:
        th = X[i, 2]
        qx, qy = math.sin(th), math.cos(th)  # thrust direction
        px, py = math.cos(th), -math.sin(th)  # body arm
        ax.plot([X[i, 0] - arm * px, X[i, 0] + arm * px], [X[i, 1] - arm * py, X[i, 1] + arm * py], "-k", lw=1.2)
        ax.plot([X[i, 0], X[i, 0] + 0.2 * qx], [X[i, 1], X[i, 1] + 0.2 * qy], "-", color="C1", lw=1.0)
    ax.plot(X[0, 0], X[0, 1], "s", color="k", label="start")
    if is_setpoint:
        ax.plot(scenario.reference.x_m, scenario.reference.y_m, "*", color="C2", ms=12, label="goal")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if any(k == "moving" for k in kinds.values()):
        sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0.0, t_end))
        fig.colorbar(sm, ax=ax, label="time [s] (moving obstacle and vehicle snapshots)", shrink=0.8)
    ax.set_title(_two_line_title(title, "path (black bars: body, orange: thrust axis)"), fontsize=10)
    return _save(fig, out / "path.png", plt)


def _plot_inputs(plt, trace: RunTrace, out: Path, title: str, max_thrust_n: float, max_moment_nm: float) -> Path:
    """Thrust and moment against their limits."""
    t = trace.t_s
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    a1.plot(t, trace.thrust_n, color="C0")
    a1.axhline(max_thrust_n, color="C3", ls="--", lw=1, label="F_max")
    a1.axhline(0.0, color="C3", ls=":", lw=1, label="0")
    a1.set_ylabel("F [N]")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t, trace.moment_nm, color="C1")
    a2.axhline(max_moment_nm, color="C3", ls="--", lw=1, label="±M_max")
    a2.axhline(-max_moment_nm, color="C3", ls="--", lw=1)
    a2.set_ylabel("M [N m]")
    a2.set_xlabel("t [s]")
    a2.legend(loc="upper right", fontsize=8)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    a1.set_title(_two_line_title(title, "inputs"), fontsize=10)
    return _save(fig, out / "inputs.png", plt)


def _plot_errors(plt, trace: RunTrace, ref: np.ndarray, out: Path, title: str) -> Path:
    """Position error against the reference, and the attitude error θ − θ_c when it was recorded."""
    t = trace.t_s
    X = trace.state
    n_ax = 2 if trace.theta_c_rad is not None else 1
    fig, axs = plt.subplots(n_ax, 1, figsize=(8, 2.8 * n_ax + 0.5), sharex=True, squeeze=False)
    a = axs[0, 0]
    a.plot(t, X[:, 0] - ref[:, 0], label="x − x_d")
    a.plot(t, X[:, 1] - ref[:, 1], label="y − y_d")
    a.plot(t, np.hypot(X[:, 0] - ref[:, 0], X[:, 1] - ref[:, 1]), "k", lw=1, label="|p − p_d|")
    a.set_ylabel("position error [m]")
    a.legend(loc="upper right", fontsize=8)
    a.grid(True, alpha=0.3)
    a.set_title(_two_line_title(title, "tracking errors"), fontsize=10)
    if trace.theta_c_rad is not None:
        e = np.angle(np.exp(1j * (X[:, 2] - trace.theta_c_rad)))
        b = axs[1, 0]
        b.plot(t, e, color="C4", label="θ − θ_c (wrapped)")
        b.set_ylabel("angle error [rad]")
        b.legend(loc="upper right", fontsize=8)
        b.grid(True, alpha=0.3)
    axs[-1, 0].set_xlabel("t [s]")
    return _save(fig, out / "errors.png", plt)


def _plot_clearance(plt, trace: RunTrace, radii: dict, out: Path, title: str) -> Path:
    """Distance to each physical disk, and the barriers ĥ when they were recorded."""
    t = trace.t_s
    X = trace.state
    n_ax = 2 if trace.h else 1
    fig, axs = plt.subplots(n_ax, 1, figsize=(8, 2.8 * n_ax + 0.5), sharex=True, squeeze=False)
    a = axs[0, 0]
    for oid, c in trace.obstacle_centers_m.items():
        cl = np.hypot(X[:, 0] - c[:, 0], X[:, 1] - c[:, 1]) - radii.get(oid, 0.0)
        a.plot(t, cl, label=f"{oid} (min {np.min(cl):+.3f} m)")
    a.axhline(0.0, color="C3", lw=1)
    a.set_ylabel("clearance [m]")
    a.legend(loc="upper right", fontsize=8)
    a.grid(True, alpha=0.3)
    a.set_title(_two_line_title(title, "distance to each physical disk" + (", and the barrier ĥ" if trace.h else "")),
                fontsize=10)
    if trace.h:
        b = axs[1, 0]
        for oid, hv in trace.h.items():
            finite = hv[np.isfinite(hv)]
            low = f" (min {np.min(finite):+.3g})" if finite.size else ""
            b.plot(t, hv, label=f"ĥ {oid}{low}")
        b.axhline(0.0, color="C3", lw=1)
        b.set_yscale("symlog", linthresh=1.0)
        b.set_ylabel("ĥ [m²/s]")
        b.legend(loc="upper right", fontsize=8)
        b.grid(True, alpha=0.3)
    axs[-1, 0].set_xlabel("t [s]")
    return _save(fig, out / "clearance.png", plt)


def _snapshot_indices(t: np.ndarray, period_s: float) -> list[int]:
    if len(t) == 0:
        return []
    out = [0]
    nxt = float(t[0]) + period_s
    for i in range(1, len(t)):
        if t[i] >= nxt:
            out.append(i)
            nxt += period_s
    return out


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
