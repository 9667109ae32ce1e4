"""``python3 -m companion.lab.deadlock [--seed S] [--out docs/deadlock_table.md]``: fly the seeded deadlock
layout family in-process (perfect information) with the escape off (BEFORE) and on (AFTER), and each layout
once more with its obstacles removed, and print (or write) the table of docs/deadlock.md.

The family (:func:`layouts`, the one tests/test_deadlock.py flies): from rest and upright at the origin, a
setpoint 4-6 m away in every direction of the plane (``n_single`` directions evenly spread over the full
circle, so straight up, straight down, horizontal and oblique, where gravity makes them differ), with

* ``single``: one disk of radius 0.5-1.5 m whose centre is 0-0.2 m off the segment (either side), between
  the two ends, with both ends at least 0.3 m outside its augmented safe disk, whatever the offset (so for
  radii above ~1.09 m the distance is drawn from [2 (sqrt(1.9) b + 0.5), 6] m rather than [4, 6] m);
* ``pocket``: two disks side by side across the segment whose safe disks overlap (a notch the line runs
  into), or three (a cup opening towards the start: one on the segment, two wings beside it and nearer the
  start), radii 0.5-0.8 m (two) or 0.5-0.7 m (three), distance 5-6 m.

Every obstacle uses β = 1.5, σ1 with k1σ = 0.8 (β − 1) b², k2σ = 1 /m, k3σ = 0 (math.md's starting values).
The ground is 10 m below the start.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import math
import statistics
import sys
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from companion.config.scenario import (
    BarrierConfig,
    InitialState,
    ObstacleConfig,
    Scenario,
    SetpointReference,
    SigmaConfig,
)
from companion.control.settings import ControllerConfig

BETA = 1.5
K1_FRACTION = 0.8  # k1σ = K1_FRACTION (β − 1) b²
SAFE_FACTOR = math.sqrt(BETA + K1_FRACTION * (BETA - 1.0))  # augmented safe radius / b
END_CLEARANCE_M = 0.3  # both ends at least this far outside every augmented safe disk
GOAL_RADIUS_M = 0.05
DURATION_S = 25.0
GROUND_Y_M = -10.0


def _barrier(b: float) -> BarrierConfig:
    return BarrierConfig(BETA, SigmaConfig("sigma1", K1_FRACTION * (BETA - 1.0) * b * b, 1.0, 0.0))


def _disk(oid: str, c: tuple[float, float], b: float) -> ObstacleConfig:
    return ObstacleConfig(oid, "static", float(b), _barrier(b), center_m=(float(c[0]), float(c[1])))


@dataclass(frozen=True)
class Layout:
    name: str
    kind: str  # single | pocket2 | pocket3
    direction_deg: float  # of the goal from the start, counter-clockwise from +x (90: straight up)
    distance_m: float
    scenario: Scenario

    def without_obstacles(self) -> Scenario:
        return dataclasses.replace(self.scenario, name=self.name + "-free", obstacles=())


def _scenario(name: str, goal: tuple[float, float], obstacles: Sequence[ObstacleConfig]) -> Scenario:
    return Scenario(name=name, description="deadlock layout family (companion/lab/deadlock.py)", duration_s=DURATION_S,
                    initial_state=InitialState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                    reference=SetpointReference(float(goal[0]), float(goal[1])), obstacles=tuple(obstacles),
                    ground_y_m=GROUND_Y_M, source=f"companion.lab.deadlock:{name}")


def _ends_clear(goal: np.ndarray, obstacles: Sequence[ObstacleConfig]) -> bool:
    for o in obstacles:
        c = np.asarray(o.center_m)
        need = SAFE_FACTOR * o.radius_m + END_CLEARANCE_M
        if np.hypot(*c) < need or np.hypot(*(goal - c)) < need:
            return False
    return True


def layouts(seed: int = 16, n_single: int = 32, n_pocket: int = 10) -> list[Layout]:
    """The seeded family: ``n_single`` one-disk layouts, then ``n_pocket`` pockets (alternately 2 and 3 disks)."""
    rng = np.random.default_rng(seed)
    out: list[Layout] = []
    for i in range(n_single):
        psi = 2.0 * math.pi * i / n_single
        e1 = np.array((math.cos(psi), math.sin(psi)))
        e2 = np.array((-e1[1], e1[0]))
        b = float(rng.uniform(0.5, 1.5))
        need = SAFE_FACTOR * b + END_CLEARANCE_M + 0.2  # + the largest offset
        L = float(rng.uniform(max(4.0, 2.0 * need), 6.0))
        off = float(rng.uniform(0.0, 0.2)) * (1.0 if rng.random() < 0.5 else -1.0)
        along = float(rng.uniform(need, L - need))
        goal = L * e1
        c = along * e1 + off * e2
        obs = [_disk("disk", (c[0], c[1]), b)]
        assert _ends_clear(goal, obs)
        out.append(Layout(f"s{i:02d}", "single", math.degrees(psi), L, _scenario(f"s{i:02d}", (goal[0], goal[1]), obs)))
    for i in range(n_pocket):
        psi = float(rng.uniform(0.0, 2.0 * math.pi))
        e1 = np.array((math.cos(psi), math.sin(psi)))
        e2 = np.array((-e1[1], e1[0]))
        L = float(rng.uniform(5.0, 6.0))
        goal = L * e1
        off = float(rng.uniform(0.0, 0.2)) * (1.0 if rng.random() < 0.5 else -1.0)
        for _ in range(100):
            if i % 2 == 0:  # two disks side by side across the segment: a notch
                b = float(rng.uniform(0.5, 0.8))
                w = float(rng.uniform(0.8, 1.1)) * b  # half the centre distance: safe disks overlap (SAFE_FACTOR > 1.1)
                m = (0.5 * L + float(rng.uniform(-0.3, 0.3))) * e1 + off * e2
                obs = [_disk("p0", tuple(m + w * e2), b), _disk("p1", tuple(m - w * e2), b)]
                kind = "pocket2"
            else:  # a cup: one on the segment, two wings nearer the start
                b = float(rng.uniform(0.5, 0.7))
                m = (0.5 * L + 0.5 + float(rng.uniform(-0.2, 0.2))) * e1 + off * e2
                a = float(rng.uniform(0.7, 0.9)) * b
                w = float(rng.uniform(1.5, 1.7)) * b
                obs = [_disk("mid", tuple(m), b), _disk("wing0", tuple(m - a * e1 + w * e2), b),
                       _disk("wing1", tuple(m - a * e1 - w * e2), b)]
                kind = "pocket3"
            if _ends_clear(goal, obs):
                break
        else:
            raise RuntimeError(f"pocket {i}: no layout with both ends clear in 100 draws")
        out.append(Layout(f"p{i:02d}", kind, math.degrees(psi), L, _scenario(f"p{i:02d}", (goal[0], goal[1]), obs)))
    return out


def config_with_escape(config: ControllerConfig, enabled: bool) -> ControllerConfig:
    return dataclasses.replace(config, escape=dataclasses.replace(config.escape, enabled=enabled))


def fly(scenario: Scenario, config: ControllerConfig) -> dict[str, Any]:
    """One in-process flight; the figures the tests and the table use."""
    from companion.lab.simulate import run_scenario

    res = run_scenario(scenario, config)
    s = res.summary
    settle = s["settle_time_s"]
    return {
        "name": scenario.name,
        "reached": settle is not None and s["final_error_m"] <= GOAL_RADIUS_M,
        "time_to_goal_s": settle,
        "final_error_m": s["final_error_m"],
        "min_clearance_m": s["min_clearance_m"],
        "max_cbf_residual": s["max_cbf_residual"],
        "residual_per_step_max": max((r["max_cbf_residual"] for r in res.step_rows), default=0.0),
        "infeasible_steps": s["infeasible_steps"],
        "fallback_steps": s["fallback_steps"],
        "stall_events": s["stall_events"],
        "stall_steps": s["stall_steps"],
        "stall_at_end": int(res.step_rows[-1]["stall"]) if res.step_rows else 0,
    }


def fly_family(config: ControllerConfig, family: Sequence[Layout], *, escape: bool, obstacles: bool = True) -> list[dict]:
    cfg = config_with_escape(config, escape)
    return [fly(lay.scenario if obstacles else lay.without_obstacles(), cfg) for lay in family]


def _stats(family: Sequence[Layout], runs: Sequence[dict], free: Sequence[dict]) -> dict[str, Any]:
    n = len(runs)
    ratios = [r["time_to_goal_s"] / f["time_to_goal_s"] for r, f in zip(runs, free)
              if r["reached"] and f["reached"] and f["time_to_goal_s"]]
    return {
        "n": n,
        "reached": sum(r["reached"] for r in runs),
        "ratio_median": statistics.median(ratios) if ratios else None,
        "ratio_worst": max(ratios) if ratios else None,
        "min_clearance_m": min(r["min_clearance_m"] for r in runs),
        "infeasible_steps": sum(r["infeasible_steps"] for r in runs),
        "max_residual": max(r["max_cbf_residual"] for r in runs),
        "stall_events": sum(r["stall_events"] for r in runs),
        "stalled_layouts": sum(r["stall_events"] > 0 for r in runs),
        "infeasible_layouts": sum(r["infeasible_steps"] > 0 for r in runs),
    }


def table(config: ControllerConfig, seed: int = 16) -> tuple[str, dict]:
    fam = layouts(seed)
    free = fly_family(config, fam, escape=True, obstacles=False)
    before = fly_family(config, fam, escape=False)
    after = fly_family(config, fam, escape=True)
    groups = {"single (1 disk)": [i for i, l in enumerate(fam) if l.kind == "single"],
              "pocket (2-3 disks)": [i for i, l in enumerate(fam) if l.kind != "single"],
              "all": list(range(len(fam)))}

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    lines = [f"Seed {seed}, {len(fam)} layouts, {_dt.date.today().isoformat()}; in-process (`run_scenario`, "
             "perfect information, 250 Hz control, RK4 at 1 kHz), config/controller.yaml. Time ratio: time to goal "
             "(error within 5 cm to the end) over the same layout with the obstacles removed, over the runs that "
             "reached the goal.", "",
             "| layouts | escape | reached (5 cm) | time ratio median | time ratio worst | min clearance (m) | "
             "infeasible steps (layouts) | max CBF residual | layouts with a stall (stalls) |",
             "|---|---|---|---|---|---|---|---|---|"]
    stats = {}
    for gname, idx in groups.items():
        for label, runs in (("off (BEFORE)", before), ("on (AFTER)", after)):
            st = _stats([fam[i] for i in idx], [runs[i] for i in idx], [free[i] for i in idx])
            stats[(gname, label)] = st
            lines.append(f"| {gname} | {label} | {st['reached']}/{st['n']} | {f(st['ratio_median'], '.2f')} | "
                         f"{f(st['ratio_worst'], '.2f')} | {st['min_clearance_m']:.3f} | {st['infeasible_steps']} "
                         f"({st['infeasible_layouts']}) | {st['max_residual']:.1e} | {st['stalled_layouts']} "
                         f"({st['stall_events']}) |")
    lines += ["", "Per layout (dir: direction of the goal from the start, degrees counter-clockwise from +x, 90 = "
              "straight up; t: time to goal; free: the same layout without obstacles; BEFORE's final error where it "
              "missed):", "",
              "| layout | kind | dir (deg) | dist (m) | BEFORE | AFTER | AFTER t (s) | free t (s) | ratio | "
              "min clearance BEFORE / AFTER (m) | infeasible steps BEFORE / AFTER | stalls AFTER |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lay, b, a, fr in zip(fam, before, after, free):
        ratio = (a["time_to_goal_s"] / fr["time_to_goal_s"]) if a["reached"] and fr["reached"] else None
        lines.append(f"| {lay.name} | {lay.kind} | {lay.direction_deg:.0f} | {lay.distance_m:.2f} | "
                     f"{'reached' if b['reached'] else 'missed by %.2f m' % b['final_error_m']} | "
                     f"{'reached' if a['reached'] else 'missed by %.2f m' % a['final_error_m']} | "
                     f"{f(a['time_to_goal_s'], '.2f')} | {f(fr['time_to_goal_s'], '.2f')} | {f(ratio, '.2f')} | "
                     f"{b['min_clearance_m']:.3f} / {a['min_clearance_m']:.3f} | {b['infeasible_steps']} / "
                     f"{a['infeasible_steps']} | {a['stall_events']} |")
    return "\n".join(lines) + "\n", {"before": before, "after": after, "free": free, "stats": stats}


def main(argv: list[str] | None = None) -> int:
    from companion.config.controller import DEFAULT_CONTROLLER_CONFIG, load_controller_config

    p = argparse.ArgumentParser(prog="python3 -m companion.lab.deadlock", description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=16)
    p.add_argument("--config", default=str(DEFAULT_CONTROLLER_CONFIG))
    p.add_argument("--out", default=None, help="write the table (markdown) here instead of stdout")
    args = p.parse_args(argv)
    text, _ = table(load_controller_config(args.config), args.seed)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
