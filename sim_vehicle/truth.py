"""The truth log (``DIR/truth.csv``, physics grid, from mission start) and ``DIR/truth_summary.json``."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

BASE_COLUMNS = ["t_s", "time_boot_ms", "x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s",
                "thrust_n", "moment_nm", "mode", "armed"]


# the 3D vehicle's further columns, after clearance_m (the in-plane columns above are its projection)
COLUMNS_3D = ["north_m", "east_m", "down_m", "lateral_m", "roll_rad", "pitch_rad", "yaw_rad", "heading_error_rad"]


def truth_columns(obstacle_ids: list[str], extra: list[str] | tuple[str, ...] = ()) -> list[str]:
    cols = list(BASE_COLUMNS)
    for oid in obstacle_ids:
        cols += [f"obs_{oid}_x_m", f"obs_{oid}_y_m", f"clearance_{oid}_m"]
    cols.append("clearance_m")
    cols += list(extra)
    return cols


class TruthLog:
    """Buffered CSV writer with running minima; ``close()`` flushes (call it on every exit path)."""

    def __init__(self, out_dir: str | Path, obstacle_ids: list[str], extra_columns: list[str] | tuple[str, ...] = ()
                 ) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "truth.csv"
        self.ids = list(obstacle_ids)
        self._f = open(self.path, "w", buffering=1 << 20, newline="")
        self._f.write(",".join(truth_columns(self.ids, extra_columns)) + "\n")
        # one format for the whole row; '%.9g' of inf is 'inf' (no obstacles: clearance_m = inf)
        self._fmt = ("%.6f,%.10g" + ",%.9g" * 8 + ",%s,%d" + ",%.9g,%.9g,%.9g" * len(self.ids) + ",%.9g"
                     + ",%.9g" * len(extra_columns) + "\n")
        self.rows = 0
        self.min_by_obstacle = [math.inf] * len(self.ids)
        self.min_clearance = math.inf
        self._closed = False

    def row(self, t_s: float, time_boot_ms: float, state: tuple[float, ...], thrust_n: float, moment_nm: float,
            mode: str, armed: bool, centers: list[tuple[float, float]], clearances: list[float],
            extra: tuple[float, ...] = ()) -> None:
        x, y, th, vx, vy, w = state
        values: list = [t_s, time_boot_ms, x, y, th, vx, vy, w, thrust_n, moment_nm, mode, 1 if armed else 0]
        mins = self.min_by_obstacle
        cmin = math.inf
        for j, d in enumerate(clearances):
            c = centers[j]
            values += (c[0], c[1], d)
            if d < mins[j]:
                mins[j] = d
            if d < cmin:
                cmin = d
        if cmin < self.min_clearance:
            self.min_clearance = cmin
        values.append(cmin)
        if extra:
            values += extra
        self._f.write(self._fmt % tuple(values))
        self.rows += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


def write_summary(out_dir: str | Path, summary: dict[str, Any]) -> Path:
    """Write ``truth_summary.json`` atomically (a reader never sees half a file)."""
    path = Path(out_dir) / "truth_summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path
