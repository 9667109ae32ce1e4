"""What a campaign reports: DIR/runs.csv, the summary's counts and clearance percentiles, the three figures.

Read by :mod:`companion.lab.campaign` (which flies the runs) on the rows its runs returned; nothing here flies.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np


def write_runs_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _finite(v: Any) -> bool:
    return v is not None and math.isfinite(float(v))


def _clearances(rows: list[dict]) -> np.ndarray:
    return np.array([r["min_clearance_m"] for r in rows if _finite(r.get("min_clearance_m"))], dtype=float)


def summarise(rows: Iterable[dict]) -> dict:
    rows = list(rows)
    ok = [r for r in rows if r.get("ok")]
    clear = _clearances(ok)

    def pct(q: float) -> float | None:
        return float(np.percentile(clear, q)) if clear.size else None

    collided = [r["index"] for r in ok if r["collided"]]
    return {
        "runs_ok": len(ok),
        "runs_failed": len(rows) - len(ok),
        "failed_runs": [{"index": r["index"], "error": r["error"]} for r in rows if not r.get("ok")],
        # flights whose companion ended before its mission started (no truth clearance to report)
        "runs_never_flew": [r["index"] for r in ok if not _finite(r.get("min_clearance_m"))],
        "collisions": len(collided),
        "collided_runs": collided,
        "min_clearance_m": {"min": pct(0), "p5": pct(5), "median": pct(50), "max": pct(100)},
        "infeasible_steps_total": int(sum(r["infeasible_steps"] for r in ok)),
        "runs_with_infeasible_steps": int(sum(1 for r in ok if r["infeasible_steps"] > 0)),
        "fallback_steps_total": int(sum(r["fallback_steps"] for r in ok)),
        "runs_with_fallback_steps": int(sum(1 for r in ok if r["fallback_steps"] > 0)),
        "unverified_steps_total": int(sum(r["unverified_steps"] for r in ok)),
        "failsafes_total": int(sum(r["failsafes"] for r in ok)),
        # the companion's watchdog ended the flight with its safe stop (exit 7): the run still counts, its
        # clearance is the truth over what was flown; the reasons say why (on a loaded machine: wall-clock
        # heartbeat/telemetry timeouts)
        "aborted_runs": [{"index": r["index"], "exit_code": r.get("companion_exit_code"),
                          "reason": r.get("exit_reason")} for r in ok if r.get("aborted")],
        "runs_with_failsafe": int(sum(1 for r in ok if r["failsafes"] > 0)),
        "final_error_m_median": float(np.median([r["final_error_m"] for r in ok if r["final_error_m"] is not None]))
        if ok else None,
    }


def write_plots(plot_dir: Path, rows: list[dict], margin: float) -> list[Path]:
    """The campaign's three figures: the clearance histogram, clearance against each mismatch, the counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r.get("ok") and _finite(r.get("min_clearance_m"))]
    clear = _clearances(ok)
    coll = np.array([bool(r["collided"]) for r in ok], dtype=bool)
    return [_plot_clearance_hist(plt, plot_dir, ok, clear, coll, margin),
            _plot_clearance_vs_mismatch(plt, plot_dir, ok, clear, coll, margin),
            _plot_counts(plt, plot_dir, rows, margin)]


def _plot_clearance_hist(plt, plot_dir: Path, ok: list[dict], clear: np.ndarray, coll: np.ndarray, margin: float) -> Path:
    """Histogram of the ground-truth minimum clearance of the runs that flew."""
    fig, ax = plt.subplots(figsize=(6, 4))
    if clear.size:
        ax.hist(clear, bins=max(5, min(50, clear.size // 5)), color="tab:blue")
    ax.axvline(0.0, color="r", ls="--", label="contact")
    ax.set_xlabel("ground-truth minimum clearance [m]")
    ax.set_ylabel("runs")
    ax.set_title(f"{len(ok)} runs, margin {margin:g}: {int(coll.sum())} collisions")
    ax.legend()
    fig.tight_layout()
    p = plot_dir / "clearance_hist.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _plot_clearance_vs_mismatch(plt, plot_dir: Path, ok: list[dict], clear: np.ndarray, coll: np.ndarray, margin: float) -> Path:
    """Minimum clearance against each drawn mismatch, collisions in red."""
    keys = [("mass_scale", "mass scale"), ("thrust_scale", "thrust scale"), ("inertia_scale", "inertia scale"),
            ("gust_std_n", "gust std [N]"), ("delay_s", "actuator delay [s]"), ("noise_scale", "noise scale")]
    fig, axes = plt.subplots(2, 3, figsize=(11, 6), sharey=True)
    for axx, (k, lab) in zip(axes.flat, keys):
        xs = np.array([r[k] for r in ok], dtype=float)
        axx.scatter(xs[~coll], clear[~coll], s=6, color="tab:blue")
        axx.scatter(xs[coll], clear[coll], s=12, color="tab:red", label="collided")
        axx.axhline(0.0, color="r", ls="--", lw=0.8)
        axx.set_xlabel(lab)
    for axx in axes[:, 0]:
        axx.set_ylabel("min clearance [m]")
    fig.suptitle(f"clearance vs mismatch (margin {margin:g})")
    fig.tight_layout()
    p = plot_dir / "clearance_vs_mismatch.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _plot_counts(plt, plot_dir: Path, rows: list[dict], margin: float) -> Path:
    """The counts of the summary: collisions, infeasible, fallback, failsafe, aborts, failures."""
    s = summarise(rows)
    names = ["collisions", "runs with\ninfeasible", "runs with\nfallback", "runs with\nfailsafe",
             "watchdog\naborts", "failed\nruns"]
    vals = [s["collisions"], s["runs_with_infeasible_steps"], s["runs_with_fallback_steps"], s["runs_with_failsafe"],
            len(s["aborted_runs"]), s["runs_failed"]]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(names, vals, color=["tab:red", "tab:orange", "tab:olive", "tab:purple", "tab:brown", "tab:gray"])
    for i, v in enumerate(vals):
        ax.text(i, v, str(v), ha="center", va="bottom")
    ax.set_ylabel(f"of {len(rows)} runs")
    ax.set_ylim(0.0, max(1.0, float(max(vals))) * 1.15)  # counts are >= 0: no negative axis when all are 0
    ax.set_title(f"counts (margin {margin:g}; infeasible steps {s['infeasible_steps_total']}, "
                 f"fallback steps {s['fallback_steps_total']})", fontsize=9)
    fig.tight_layout()
    p = plot_dir / "counts.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
