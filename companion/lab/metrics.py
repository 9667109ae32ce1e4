"""Run metrics computed from logged arrays (pure: no I/O).

Used by the demo on the vehicle's ground truth and by the tests; the definitions follow
``docs/scenarios.md`` and the end-to-end issue.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from companion.runtime.steplog import settle_time_s  # noqa: F401  (the product's definition, used by fly's summary)


def reference_safe_mask(
    t_s: np.ndarray,
    ref_xy_m: np.ndarray,
    obstacle_centers_m: Mapping[str, np.ndarray],
    obstacle_radii_m: Mapping[str, float],
    *,
    distance_m: float = 1.0,
    window_s: float = 2.0,
    skip_s: float = 3.0,
) -> np.ndarray:
    """True where the reference has stayed more than ``distance_m`` from every obstacle's disk for the
    last ``window_s`` seconds, and ``t_s`` is past the first ``skip_s`` seconds of the run.

    ``t_s`` must be increasing. Distances are to the physical disk (|p_d - c_j(t)| - b_j).
    """
    t_s = np.asarray(t_s, dtype=float)
    ref_xy_m = np.asarray(ref_xy_m, dtype=float)
    near = np.zeros(t_s.size, dtype=bool)
    for oid, centers in obstacle_centers_m.items():
        d = np.hypot(ref_xy_m[:, 0] - centers[:, 0], ref_xy_m[:, 1] - centers[:, 1]) - obstacle_radii_m[oid]
        near |= d <= distance_m
    # time of the latest "near" sample at or before each sample
    idx = np.where(near, np.arange(t_s.size), -1)
    last_near = np.maximum.accumulate(idx)
    last_near_t = np.where(last_near >= 0, t_s[np.clip(last_near, 0, None)], -np.inf)
    safe_for = t_s - last_near_t
    # samples before the start cannot vouch for the window: require window_s since the run began too
    return (~near) & (safe_for > window_s) & (t_s - t_s[0] >= max(skip_s, window_s))


def tracking_error_where_safe_m(error_m: np.ndarray, mask: np.ndarray) -> float | None:
    """Largest tracking error over the samples where ``mask`` holds (None if there are none)."""
    error_m = np.asarray(error_m, dtype=float)
    sel = error_m[np.asarray(mask, dtype=bool)]
    return float(sel.max()) if sel.size else None


def tracking_error_median_where_safe_m(error_m: np.ndarray, mask: np.ndarray) -> float | None:
    """Median tracking error over the samples where ``mask`` holds (None if there are none)."""
    error_m = np.asarray(error_m, dtype=float)
    sel = error_m[np.asarray(mask, dtype=bool)]
    return float(np.median(sel)) if sel.size else None
