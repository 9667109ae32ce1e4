"""The safety-first fallback's LP, solved exactly: the input (F, M) in the box that maximises the worst
normalised CBF margin ``t = min_j (n_f,j F + n_m,j M − c_j)`` (rows already normalised by the caller).

As an LP in x = (F, M, t), with every constraint written ``a·x ≤ b``::

    row j:        −n_f,j F − n_m,j M + t ≤ −c_j
    box:          −F ≤ 0,  F ≤ F_max,  −M ≤ M_max,  M ≤ M_max

This module runs the primal simplex method on it, vertex to vertex (three active constraints define a vertex
of this 3-variable LP), with Bland's rule (smallest index enters and leaves), so it cannot cycle on degenerate
vertices and ends in finitely many pivots. Each pivot is one O(k) ratio test in numpy; a 3-D polytope with
k + 4 facets has at most 2(k + 4) − 4 vertices, and the pivots only ever climb in t. The start is a box
corner, which is always feasible, so every iterate is an input inside the box whose worst margin is known.

Optimality is certified, not assumed: the multipliers λ of the final active set solve A_Wᵀ λ = (0, 0, 1) and
are all ≥ 0 (the KKT conditions of the LP), so the optimum is exact to round-off. A worst margin < 0 at that
certified optimum proves that no input within the bounds satisfies every row.

Ties (an optimal edge or face rather than a single optimal vertex, seen when a multiplier is 0) are broken
toward (F_c, 0): the point of the optimal set nearest to it, found by projecting (F_c, 0) onto the optimal
set {u in box : every margin ≥ t*} with an exact 2-variable QP (DAQP).
"""

from __future__ import annotations

import logging
import math
from typing import NamedTuple

import numpy as np

log = logging.getLogger(__name__)

_EPS_MULT = 1e-11  # a multiplier below −this marks a constraint to leave (rows have unit norm)
_EPS_DIR = 1e-12  # a direction component above this enters the ratio test
_UNIQUE_MULT = 1e-9  # every multiplier above this: the optimal vertex is the unique optimum


class MaxMinResult(NamedTuple):
    thrust_n: float
    moment_nm: float
    worst_margin: float  # min_j (n_j·u − c_j) at the returned input (computed directly, not from the LP's t)
    optimal: bool  # the simplex certified optimality (False only if the pivot cap was hit: never seen)
    pivots: int


def _corner_start(nf: np.ndarray, nm: np.ndarray, c: np.ndarray, fmax: float, mmax: float, fc: float):
    """The box corner with the largest worst margin (closest to (F_c, 0) among equals)."""
    best = None
    for f, bf in ((0.0, 0), (fmax, 1)):
        for m, bm in ((-mmax, 2), (mmax, 3)):
            worst = float(np.min(nf * f + nm * m - c))
            d = (f - fc) ** 2 + m * m
            if best is None or worst > best[0] or (worst == best[0] and d < best[1]):
                best = (worst, d, f, m, bf, bm)
    return best


def max_min_margin_lp(
    nf: np.ndarray, nm: np.ndarray, c: np.ndarray, fmax: float, mmax: float, thrust_cmd_n: float = 0.0
) -> MaxMinResult:
    """Exact max over (F, M) in [0, F_max] × [−M_max, M_max] of min_j (nf_j F + nm_j M − c_j). k ≥ 1 rows."""
    # Over 60 lines on purpose: one simplex loop whose state (the active set W, the vertex x, the multipliers
    # λ, Bland's choices) must read in one place to check the invariants the module docstring states.
    nf = np.asarray(nf, dtype=float)
    nm = np.asarray(nm, dtype=float)
    c = np.asarray(c, dtype=float)
    k = nf.size
    if k == 0:
        raise ValueError("max_min_margin_lp needs at least one row")
    # constraint matrix: the 4 box constraints first (indices 0..3), then the rows (4..4+k-1)
    m_tot = 4 + k
    A = np.empty((m_tot, 3))
    b = np.empty(m_tot)
    A[0] = (-1.0, 0.0, 0.0); b[0] = 0.0  # F ≥ 0
    A[1] = (1.0, 0.0, 0.0); b[1] = fmax  # F ≤ F_max
    A[2] = (0.0, -1.0, 0.0); b[2] = mmax  # M ≥ −M_max
    A[3] = (0.0, 1.0, 0.0); b[3] = mmax  # M ≤ M_max
    A[4:, 0] = -nf
    A[4:, 1] = -nm
    A[4:, 2] = 1.0
    b[4:] = -c
    scale = 1.0 + float(np.max(np.abs(b)))

    worst0, _d, f0, m0, bf, bm = _corner_start(nf, nm, c, fmax, mmax, thrust_cmd_n)
    j0 = 4 + int(np.argmin(nf * f0 + nm * m0 - c))
    W = [bf, bm, j0]
    x = np.array([f0, m0, worst0])
    in_w = np.zeros(m_tot, dtype=bool)
    in_w[W] = True
    obj = np.array([0.0, 0.0, 1.0])
    cap = 50 + 20 * m_tot
    pivots = 0
    optimal = False
    lam = None
    while pivots <= cap:
        B = A[W]
        try:
            lam = np.linalg.solve(B.T, obj)
        except np.linalg.LinAlgError:  # cannot happen with Bland pivots on a nonzero direction; be safe
            log.warning("max_min_margin_lp: singular active set %s after %d pivots", W, pivots)
            break
        neg = [i for i in range(3) if lam[i] < -_EPS_MULT]
        if not neg:
            optimal = True
            break
        # Bland: the active constraint of smallest index with a negative multiplier leaves
        pos = min(neg, key=lambda i: W[i])
        e = np.zeros(3)
        e[pos] = -1.0
        d = np.linalg.solve(B, e)  # a_leave·d = −1 (move off it), the other two stay active
        ad = A @ d
        slack = b - A @ x
        np.maximum(slack, 0.0, out=slack)
        cand = (ad > _EPS_DIR) & ~in_w
        if not cand.any():  # unbounded in t: impossible with ≥ 1 row (t ≤ row margin)
            log.warning("max_min_margin_lp: unbounded direction after %d pivots (rows %d)", pivots, k)
            break
        idx = np.flatnonzero(cand)
        ratios = slack[idx] / ad[idx]
        rmin = float(ratios.min())
        # Bland: among the tied blocking constraints, the smallest index enters
        enter = int(idx[np.flatnonzero(ratios <= rmin + 1e-15 * (1.0 + rmin))[0]])
        in_w[W[pos]] = False
        W[pos] = enter
        in_w[enter] = True
        try:
            x = np.linalg.solve(A[W], b[W])  # re-solve the vertex from its active set (no drift)
        except np.linalg.LinAlgError:
            x = x + rmin * d
        pivots += 1
    if not optimal:
        log.warning("max_min_margin_lp: no optimality certificate after %d pivots (k = %d)", pivots, k)

    F = min(max(float(x[0]), 0.0), fmax)
    M = min(max(float(x[1]), -mmax), mmax)
    worst = float(np.min(nf * F + nm * M - c))
    if optimal and lam is not None and not bool(np.all(lam > _UNIQUE_MULT)):
        # the optimal set may be an edge or a face: take its point nearest to (F_c, 0)
        t_star = worst
        proj = _nearest_on_optimal_set(nf, nm, c, fmax, mmax, thrust_cmd_n, t_star, scale)
        if proj is not None:
            F2, M2 = proj
            worst2 = float(np.min(nf * F2 + nm * M2 - c))
            if worst2 >= t_star - 1e-12 * scale:
                F, M, worst = F2, M2, worst2
    return MaxMinResult(F, M, worst, optimal, pivots)


def _nearest_on_optimal_set(nf, nm, c, fmax, mmax, fc, t_star, scale):
    """argmin |u − (F_c, 0)|² s.t. nf_j F + nm_j M ≥ c_j + t* − tiny, u in the box (DAQP, exact); None if
    DAQP does not report it solved."""
    import daqp

    k = nf.size
    H = np.eye(2)
    f = np.array([-fc, 0.0])
    Aq = np.column_stack((nf, nm))
    tiny = 1e-13 * scale
    bu = np.concatenate(([fmax, mmax], np.full(k, 1e30)))
    bl = np.concatenate(([0.0, -mmax], c + t_star - tiny))
    sense = np.zeros(2 + k, dtype=np.int32)
    xq, _fval, flag, _info = daqp.solve(H, f, Aq, bu, bl, sense, primal_tol=1e-13)
    if flag != 1 or not (math.isfinite(xq[0]) and math.isfinite(xq[1])):
        return None
    return min(max(float(xq[0]), 0.0), fmax), min(max(float(xq[1]), -mmax), mmax)
