"""``companion bench [--json PATH]``: speed and scale, measured side by side; prints a table."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from companion.bench import SECTIONS, run


def _loop_rows(L: list[str], title: str, loop: dict) -> None:
    """The loop-rate table: late steps and latency per control rate."""
    L.append(f"| {title} | late steps | late fraction | latency median / p99 µs |")
    L.append("|---|---|---|---|")
    for rate, s in loop.items():
        if "error" in s:
            L.append(f"| {rate} Hz | {s['error']} | | |")
            continue
        L.append(f"| {rate} Hz | {s['late_steps']} / {s['steps']} | {s['late_fraction']:.4f} | "
                 f"{_f(s['latency_us_median'])} / {_f(s['latency_us_p99'])} |")


def _f(v, nd=1) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if abs(v) < 1e-3 and v != 0.0:
            return f"{v:.1e}"
        return f"{v:.{nd}f}"
    return str(v)


def format_table(r: dict) -> str:
    L: list[str] = []
    m = r.get("machine", {})
    L.append(f"companion bench, {r.get('date')}, {m.get('cpu', '?')}, {m.get('cpus')} cpus, Python {m.get('python')}")
    L.append("")
    if "controller_step_us" in r:
        L.append("| controller step (near layout) | median µs | p99 µs | fallback steps |")
        L.append("|---|---|---|---|")
        for k, s in r["controller_step_us"].items():
            L.append(f"| k = {k} | {_f(s['median'])} | {_f(s['p99'])} | {s.get('fallback_steps')} / {s.get('steps')} |")
        L.append(f"| ratio median k=64 / k=1 | {_f(r.get('controller_k64_over_k1'), 2)} | | |")
        L.append("")
        g = r["controller_growth_us"]
        ks = list(next(iter(g.values())).keys())
        L.append("| growth: median µs (p99) | " + " | ".join(f"k = {k}" for k in ks) + " |")
        L.append("|---|" + "---|" * len(ks))
        for layout, row in g.items():
            L.append(f"| {layout} | " + " | ".join(f"{_f(row[k]['median'])} ({_f(row[k]['p99'])})" for k in ks) + " |")
        L.append("")
    if "qp_backends" in r:
        L.append("| orientation QP alone | median µs | p99 µs | max CBF residual | unsolved / problems |")
        L.append("|---|---|---|---|---|")
        for name, s in r["qp_backends"].items():
            if "skipped" in s:
                L.append(f"| {name} | skipped: {s['skipped']} | | | |")
                continue
            label = name + (" (default)" if name == r.get("qp_default_backend") else "")
            if name == "cvxpy":
                label += f" via {s.get('solver')}"
            L.append(f"| {label} | {_f(s['median_us'])} | {_f(s['p99_us'])} | {_f(s['max_residual'])} | "
                     f"{s['unsolved']} / {s['problems']} |")
        L.append(f"| ratio cvxpy / default (median) | {_f(r.get('qp_cvxpy_over_default'))} | | | |")
        L.append("")
    if "ekf_step_us" in r:
        e = r["ekf_step_us"]
        L.append("| EKF | median µs | p99 µs |")
        L.append("|---|---|---|")
        L.append(f"| EKF step (predict + 2 updates, nothing prepared) | {_f(e['median'])} | {_f(e['p99'])} |")
        for name, label in (("filterpy", "filterpy update path"), ("precomputed", "precomputed gains")):
            u = (r.get("ekf_updates_us") or {}).get(name)
            pr = (r.get("ekf_prepare_us") or {}).get(name)
            if u:
                L.append(f"| position + attitude update after prepare(), {label} | {_f(u['median'])} | {_f(u['p99'])} |")
            if pr:
                L.append(f"| prepare() in idle time, {label} | {_f(pr['median'])} | {_f(pr['p99'])} |")
        if r.get("ekf_updates_filterpy_over_precomputed") is not None:
            L.append(f"| ratio filterpy / precomputed (updates, median) | {_f(r['ekf_updates_filterpy_over_precomputed'], 2)} | |")
        L.append("")
    if "latency_modes" in r:
        L.append("| loopback, 250 Hz: arrival -> setpoint sent | median µs | p99 µs | late steps |")
        L.append("|---|---|---|---|")
        titles = {"realtime": "real time, blocking in select (default link)", "spin": "real time, busy-polling",
                  "lockstep": "lockstep, busy-polling"}
        for mode, m in r["latency_modes"].items():
            title = titles.get(mode, mode) + (f" (link.spin_s = {m.get('spin_s')})" if m.get("spin_s") else "")
            for name, label in (("precomputed", "companion, precomputed gains (default)"),
                                ("filterpy", "companion, filterpy update path")):
                s = m.get(name)
                if not s:
                    L.append(f"| {title}: {label} | failed | | |")
                    continue
                L.append(f"| {title}: {label} | {_f(s['median'])} | {_f(s['p99'])} | {s['late_steps']} / {s['steps']} |")
            e = m.get("echo") or {}
            L.append(f"| {title}: bare pymavlink echo (floor) | {_f(e.get('median'))} | {_f(e.get('p99'))} | |")
            L.append(f"| {title}: ratio precomputed / echo, filterpy / precomputed (median) | "
                     f"{_f(m.get('precomputed_over_echo'), 2)} | {_f(m.get('filterpy_over_precomputed'), 2)} | |")
        L.append("")
    if "loop" in r and "latency_modes" not in r:
        e2e, echo = r.get("e2e_latency_us") or {}, r.get("echo_floor_us") or {}
        e2s, ecs = r.get("e2e_latency_spin_us") or {}, r.get("echo_floor_spin_us") or {}
        L.append("| loopback, real time, 250 Hz: arrival -> setpoint sent | median µs | p99 µs |")
        L.append("|---|---|---|")
        L.append(f"| companion, blocking in select (default) | {_f(e2e.get('median'))} | {_f(e2e.get('p99'))} |")
        L.append(f"| bare pymavlink echo, blocking (floor) | {_f(echo.get('median'))} | {_f(echo.get('p99'))} |")
        L.append(f"| ratio companion / echo (median) | {_f(r.get('e2e_over_echo'), 2)} | |")
        spin = e2s.get("spin_s", ecs.get("spin_s"))
        L.append(f"| companion, busy-polling (link.spin_s = {spin}) | {_f(e2s.get('median'))} | {_f(e2s.get('p99'))} |")
        L.append(f"| bare pymavlink echo, busy-polling (floor) | {_f(ecs.get('median'))} | {_f(ecs.get('p99'))} |")
        L.append(f"| ratio companion / echo, busy-polling (median) | {_f(r.get('e2e_over_echo_spin'), 2)} | |")
        L.append("")
        _loop_rows(L, "loop rate (default link)", r["loop"])
        if e2s:
            L.append(f"| 250 Hz, busy-polling | | {e2s.get('late_fraction', 0):.4f} | "
                     f"{_f(e2s.get('median'))} / {_f(e2s.get('p99'))} |")
        L.append("")
    if "latency_modes" in r and "loop" in r:
        _loop_rows(L, "loop rate (default link, precomputed gains)", r["loop"])
        L.append("")
    if "sim_realtime_factor" in r:
        s = r["sim_realtime_factor"]
        L.append("| bundled vehicle, lockstep | real-time factor |")
        L.append("|---|---|")
        L.append(f"| alone (trivial client) | {_f(s.get('alone'))}x |")
        L.append(f"| with the companion flying (a) | {_f(s.get('with_companion'))}x |")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="companion bench", description=__doc__)
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    p.add_argument("--skip", action="append", default=[], choices=sorted(SECTIONS), help="skip a section")
    p.add_argument("--quick", action="store_true", help="fewer samples (for a smoke run, not for the README)")
    p.add_argument("-v", "--verbose", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    results = run(skip=args.skip, quick=args.quick)
    print(format_table(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
        print(f"\nresults: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
