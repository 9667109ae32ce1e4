"""What a fuzz run checks afterwards: the vehicle's ground truth (finite, within limits, no thrust flown that the
real client did not send), the companion's setpoints, and the targets' reject counters against the frames sent."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import yaml

from companion.resources import config_path

VEHICLE_CONFIG = config_path("vehicle.yaml")  # the vehicle's built-in defaults (a test checks they agree)
THRUST_TOL = 1e-6  # truth.csv prints thrust_n with 9 significant digits


def vehicle_limits() -> tuple[float, float]:
    """(F_max in N including thrust_scale, M_max in N m) of the vehicle's defaults."""
    doc = yaml.safe_load(VEHICLE_CONFIG.read_text())
    f_max = float(doc["vehicle"]["thrust_max_n"]) * float(doc["mismatch"]["thrust_scale"])
    return f_max, float(doc["vehicle"]["moment_max_nm"])


def check_truth(path: Path, allowed_thrusts: list[float], f_max_n: float, m_max_nm: float) -> dict:
    """The vehicle's truth.csv: every row's thrust and moment finite and within limits; in OFFBOARD and armed,
    the thrust is one the real client sent (thrust_n / F_max within THRUST_TOL of a sent value)."""
    allowed = np.unique(np.asarray(allowed_thrusts, dtype=float))
    rows = nonfinite = out_of_limits = offboard = foreign = 0
    examples: list[dict] = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            rows += 1
            f, m = float(row["thrust_n"]), float(row["moment_nm"])
            bad = None
            if not (math.isfinite(f) and math.isfinite(m)):
                nonfinite += 1
                bad = "non-finite"
            elif not (0.0 <= f <= f_max_n * (1 + 1e-9) and abs(m) <= m_max_nm * (1 + 1e-9)):
                out_of_limits += 1
                bad = "out of limits"
            elif row["mode"] == "OFFBOARD" and row["armed"] == "1":
                offboard += 1
                u = f / f_max_n
                i = int(np.searchsorted(allowed, u))
                near = min((abs(allowed[j] - u) for j in (i - 1, i) if 0 <= j < len(allowed)), default=math.inf)
                if near > THRUST_TOL:
                    foreign += 1
                    bad = "thrust not sent by the client"
            if bad and len(examples) < 5:
                examples.append({"why": bad, **{k: row[k] for k in ("t_s", "thrust_n", "moment_nm", "mode")}})
    return {"rows": rows, "nonfinite_rows": nonfinite, "out_of_limits_rows": out_of_limits,
            "offboard_rows": offboard, "foreign_thrust_rows": foreign, "examples": examples}


def steps_setpoints(path: Path) -> tuple[list[float], int, int]:
    """(thrusts, non-finite setpoint rows, rows) of the companion's steps.csv."""
    thrusts: list[float] = []
    bad = n = 0
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            n += 1
            t, q = float(row["thrust_sp"]), float(row["pitch_rate_sp_rad_s"])
            if math.isfinite(t) and math.isfinite(q):
                thrusts.append(t)
            else:
                bad += 1
    return thrusts, bad, n


def counter_checks(expected: dict[str, int], observed: dict[str, int], drops: int) -> dict:
    """Each counter must be at least the frames sent that it must count, less the datagrams the kernel dropped
    at the target's socket (measured); a counter above what was sent for it is reported too (no exact
    upper bound is claimed: the real peer's frames may be counted as well)."""
    out = {}
    for key, n in sorted(expected.items()):
        got = observed.get(key)
        out[key] = {"sent": n, "observed": got, "at_least": max(0, n - drops),
                    "ok": got is not None and got >= n - drops}
    return out



def send_part(s) -> dict:
    if s is None:
        return {}
    return {"sent_by_class": dict(sorted(s.sent_by_class.items())), "datagrams_sent": s.datagrams_sent,
            "send_errors": s.send_errors, "stalls": s.stalls, "stalled": s.stalled, "target_socket_drops": s.target_drops, "fuzz_wall_s": round(s.wall_s, 3),
            "setpoints_seen": s.setpoints_seen, "nonfinite_setpoints_seen": s.nonfinite_setpoints_seen,
            "out_of_range_setpoints_seen": s.out_of_range_setpoints_seen,
            "setpoints_before_fuzz": s.setpoints_before_fuzz, "setpoints_while_fuzzed": s.setpoints_while_fuzzed}
