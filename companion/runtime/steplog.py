"""Per-step log (DIR/steps.csv) and the run's summary (DIR/summary.json) for ``companion fly``."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from companion.estimation.ekf import STATE_NAMES


def settle_time_s(t_s: np.ndarray, error_m: np.ndarray, tol_m: float = 0.05) -> float | None:
    """First time after which ``error_m`` stays within ``tol_m`` to the end of the run, or None."""
    t_s = np.asarray(t_s, dtype=float)
    error_m = np.asarray(error_m, dtype=float)
    if t_s.size == 0:
        return None
    outside = np.flatnonzero(~(error_m <= tol_m))
    if outside.size == 0:
        return float(t_s[0])
    last = outside[-1]
    if last == t_s.size - 1:
        return None
    return float(t_s[last + 1])


def step_columns(obstacle_ids: Sequence[str]) -> list[str]:
    cols = ["t_s", "time_boot_ms"]
    cols += [f"est_{n}" for n in STATE_NAMES]
    cols += [f"var_{n}" for n in STATE_NAMES]
    cols += ["ref_x_m", "ref_y_m", "ref_vx_m_s", "ref_vy_m_s"]
    cols += ["thrust_n", "moment_nm", "thrust_sp", "pitch_rate_sp_rad_s", "roll_rate_sp_rad_s", "yaw_rate_sp_rad_s"]
    cols += ["qp_status", "fallback", "max_cbf_residual", "min_cbf_margin", "clf_slack", "theta_c_rad"]
    for oid in obstacle_ids:
        cols += [f"h_{oid}", f"g_hat_{oid}", f"obs_{oid}_x_m", f"obs_{oid}_y_m", f"clearance_est_{oid}_m"]
    # ekf_us: position + attitude update of this period; queue_us: ATTITUDE arrival (kernel timestamp) to
    # the start of its handler (socket wait while earlier messages were processed, recv, decode);
    # send_us: encoding and the sendto call of the setpoint
    cols += ["ctrl_us", "ekf_us", "queue_us", "send_us", "latency_us", "late"]
    # a 3D vehicle: the measured offset from the plane, roll and yaw error; the thrust map's scale and hover thrust
    cols += ["lateral_m", "roll_rad", "yaw_error_rad", "thrust_scale_n", "hover_thrust_est"]
    # the dead time the step was computed across (0: none measured, or lockstep)
    cols += ["compensated_delay_s"]
    cols += ["stall"]  # 1 while the controller handles a stall of the position level (control/escape.py)
    cols += ["position_barrier"]  # 1 when the position level's barrier changed its force (cbf.position_barrier)
    return cols


class StepLog:
    """Rows are kept in memory (a 25 s flight at 250 Hz is ~6000 rows) and written at the end."""

    def __init__(self, obstacle_ids: Sequence[str]) -> None:
        self.obstacle_ids = list(obstacle_ids)
        self.columns = step_columns(self.obstacle_ids)
        self.rows: list[tuple[Any, ...]] = []

    def add(self, row: tuple[Any, ...]) -> None:
        self.rows.append(row)

    def column(self, name: str) -> np.ndarray:
        i = self.columns.index(name)
        return np.array([r[i] for r in self.rows], dtype=float) if self.rows else np.zeros(0)

    def write_csv(self, path: Path) -> None:
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            # the csv module writes a float as str(v): the shortest repr that reads back to the same float ('nan',
            # 'inf' for the others), also for a numpy float (whose repr would be 'np.float64(...)')
            w.writerows(self.rows)


def percentile(values: Sequence[float], q: float) -> float | None:
    if not len(values):
        return None
    s = sorted(values)
    return float(s[min(len(s) - 1, max(0, int(math.ceil(q * len(s))) - 1))])


def write_summary(path: Path, summary: dict) -> None:
    path.write_text(json.dumps(summary, indent=2, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(type(o).__name__)
