"""The orientation-level QP in z = (F, M, δ) behind one backend interface (math.md, "Orientation level")::

    min  ½ λ1 (F − F_c)² + ½ M² + ½ λ2 δ²
    s.t. clf_m · M − δ ≤ clf_rhs                      (the CLF row V̇_θ(M) + η2 V_θ ≤ δ, rearranged)
         A_F,j F + A_M,j M ≥ rhs_j                     (one hard CBF row per obstacle)
         0 ≤ F ≤ F_max,  −M_max ≤ M ≤ M_max            (δ is free)

Backends (same problem in, same typed solution out; both built once per problem shape and reused):
- ``daqp``: DAQP, an exact dense dual active-set solver; CBF rows are passed normalised to unit norm and
  the primal feasibility tolerance is set far below the residual bar.
- ``osqp``: OSQP (ADMM), set up once per number of rows with a fixed sparsity pattern (explicit entries even
  when a coefficient is zero), then updated each step (q, A values, l, u), warm-started, with tight
  tolerances and solution polishing.

A backend only reports what its solver said; the controller verifies every solution (CBF residuals on the
input actually applied, bounds, finiteness) and owns the fallback. ``max_min_margin`` is that fallback's
exact solver; ``solve_without_cbf`` the closed form of the row-free problem.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence as _SequenceABC
from typing import NamedTuple, Protocol, Sequence

import numpy as np

from companion.control.lp import max_min_margin_lp
from companion.control.settings import OsqpSettings

_INF = 1e30  # DAQP's and OSQP's "infinity"
_ENUMERATE_UP_TO = 3  # rows; measured: enumeration ≈ 10-30 µs at k ≤ 3, the simplex ≈ 80 µs (numpy overhead)


class CbfRow(NamedTuple):
    a_f: float
    a_m: float
    rhs: float  # the row holds when a_f F + a_m M ≥ rhs


class RowArray(_SequenceABC):
    """CBF rows held as three float arrays (the controller's vectorised path for many obstacles).

    A read-only ``Sequence[CbfRow]``: iterating or indexing gives ``CbfRow``s, so every consumer of
    ``OrientationProblem.rows`` works unchanged; backends that know it read the arrays directly.
    """

    __slots__ = ("a_f", "a_m", "rhs")

    def __init__(self, a_f: np.ndarray, a_m: np.ndarray, rhs: np.ndarray) -> None:
        self.a_f = np.asarray(a_f, dtype=float)
        self.a_m = np.asarray(a_m, dtype=float)
        self.rhs = np.asarray(rhs, dtype=float)
        if not (self.a_f.shape == self.a_m.shape == self.rhs.shape and self.a_f.ndim == 1):
            raise ValueError(f"RowArray: a_f, a_m, rhs must be 1-D of one length, got shapes "
                             f"{self.a_f.shape}, {self.a_m.shape}, {self.rhs.shape}")

    @classmethod
    def from_arrays(cls, a_f: np.ndarray, a_m: np.ndarray, rhs: np.ndarray) -> "RowArray":
        """Without the checks: for float arrays of one 1-D shape built by the controller."""
        obj = cls.__new__(cls)
        obj.a_f, obj.a_m, obj.rhs = a_f, a_m, rhs
        return obj

    def __len__(self) -> int:
        return self.a_f.size

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return RowArray(self.a_f[i], self.a_m[i], self.rhs[i])
        return CbfRow(float(self.a_f[i]), float(self.a_m[i]), float(self.rhs[i]))

    def __iter__(self):
        return (CbfRow(a, b, c) for a, b, c in zip(self.a_f.tolist(), self.a_m.tolist(), self.rhs.tolist()))

    def __repr__(self) -> str:
        return f"RowArray(k={len(self)})"


class OrientationProblem(NamedTuple):
    thrust_cmd_n: float  # F_c
    clf_m: float  # coefficient of M in the CLF row
    clf_rhs: float
    rows: tuple[CbfRow, ...]


class QPStatus(enum.Enum):
    SOLVED = "solved"
    INFEASIBLE = "infeasible"  # the solver proved the rows (with the bounds) cannot all hold
    FAILED = "failed"  # anything else: iteration limit, inaccurate, numerical trouble


class QPSolution(NamedTuple):
    thrust_n: float
    moment_nm: float
    slack: float
    status: QPStatus
    iterations: int
    raw_status: str  # the solver's own status, for logs


class QPBackend(Protocol):
    name: str

    def solve(self, problem: OrientationProblem) -> QPSolution: ...

    def set_limits(self, lim: "QPLimits") -> None: ...


class QPLimits(NamedTuple):
    lambda1: float
    lambda2: float
    max_thrust_n: float
    max_moment_nm: float


def cbf_residuals(rows: Sequence[CbfRow], thrust_n: float, moment_nm: float) -> list[float]:
    """max(0, rhs − (a_f F + a_m M)) per row: how much each CBF row is violated by (F, M)."""
    out = []
    for r in rows:
        v = r.rhs - (r.a_f * thrust_n + r.a_m * moment_nm)
        out.append(v if v > 0.0 else 0.0)
    return out


def objective(problem: OrientationProblem, lim: QPLimits, thrust_n: float, moment_nm: float, slack: float) -> float:
    d = thrust_n - problem.thrust_cmd_n
    return 0.5 * lim.lambda1 * d * d + 0.5 * moment_nm * moment_nm + 0.5 * lim.lambda2 * slack * slack


def min_slack(problem: OrientationProblem, moment_nm: float) -> float:
    """The smallest δ that satisfies the CLF row for this M (δ's optimum for fixed M)."""
    v = problem.clf_m * moment_nm - problem.clf_rhs
    return v if v > 0.0 else 0.0


def solve_without_cbf(problem: OrientationProblem, lim: QPLimits) -> QPSolution:
    """Exact solution of the row-free problem: F = clip(F_c), and M minimises ½M² + ½λ2 max(0, cM − b)² on
    [−M_max, M_max] (convex in one variable: the unconstrained minimiser, clipped)."""
    f = min(max(problem.thrust_cmd_n, 0.0), lim.max_thrust_n)
    c = problem.clf_m
    b = problem.clf_rhs
    if b >= 0.0:
        m = 0.0  # M = 0 meets the CLF row with δ = 0
    else:
        m = lim.lambda2 * c * b / (1.0 + lim.lambda2 * c * c)
    m = min(max(m, -lim.max_moment_nm), lim.max_moment_nm)
    return QPSolution(f, m, min_slack(problem, m), QPStatus.SOLVED, 0, "closed_form")


def max_min_margin(
    rows: Sequence[CbfRow], lim: QPLimits, thrust_cmd_n: float = 0.0
) -> tuple[float, float, float]:
    """The safety-first fallback: (F, M) in the input box that maximises the worst normalised CBF margin
    min_j (a_f,j F + a_m,j M − rhs_j) / |(a_f,j, a_m,j)|. Returns (F, M, worst margin).

    This LP in (F, M, t) is solved exactly by the primal simplex method with Bland's rule and a certified
    optimum (``companion.control.lp``): O(k) per pivot, at most O(k) vertices. Rows of norm ≤ 1e-12 are
    left unnormalised. Ties (an optimal edge or face) are broken toward (F_c, 0): the nearest point of the
    optimal set. A worst margin < 0 proves that no input within the bounds satisfies every row. Up to
    ``_ENUMERATE_UP_TO`` rows the (equally exact) vertex enumeration is used instead: faster there; its ties
    go to the optimal vertex nearest to (F_c, 0).
    """
    fmax = lim.max_thrust_n
    mmax = lim.max_moment_nm
    if not len(rows):
        return min(max(thrust_cmd_n, 0.0), fmax), 0.0, math.inf
    if len(rows) <= _ENUMERATE_UP_TO:  # a handful of rows: the enumeration is exact and cheaper than numpy
        return max_min_margin_enumeration(rows, lim, thrust_cmd_n)
    if isinstance(rows, RowArray):
        af, am, rhs = rows.a_f, rows.a_m, rows.rhs
    else:
        arr = np.array([(r.a_f, r.a_m, r.rhs) for r in rows], dtype=float)
        af, am, rhs = arr[:, 0], arr[:, 1], arr[:, 2]
    n = np.hypot(af, am)
    n = np.where(n > 1e-12, n, 1.0)
    res = max_min_margin_lp(af / n, am / n, rhs / n, fmax, mmax, thrust_cmd_n)
    return res.thrust_n, res.moment_nm, res.worst_margin


def max_min_margin_enumeration(
    rows: Sequence[CbfRow], lim: QPLimits, thrust_cmd_n: float = 0.0
) -> tuple[float, float, float]:
    """:func:`max_min_margin` for up to ``_ENUMERATE_UP_TO`` rows (there it is faster than the simplex), and the
    tests' independent reference for the simplex at more rows: O(k⁵), far too slow for a control loop beyond a
    few rows.

    This LP in (F, M, t) is solved exactly by enumeration: its optimum lies on a vertex where two of these
    lines meet: the four box edges and the lines where two rows' margins are equal. Ties are broken
    toward (F_c, 0). A worst margin < 0 proves that no input within the bounds satisfies every row.
    """
    fmax = lim.max_thrust_n
    mmax = lim.max_moment_nm
    norm_rows = []
    for r in rows:
        n = math.hypot(r.a_f, r.a_m)
        if not n > 1e-12:
            n = 1.0
        norm_rows.append((r.a_f / n, r.a_m / n, r.rhs / n))
    if not norm_rows:
        return min(max(thrust_cmd_n, 0.0), fmax), 0.0, math.inf
    lines = [(1.0, 0.0, 0.0), (1.0, 0.0, fmax), (0.0, 1.0, -mmax), (0.0, 1.0, mmax)]
    for i in range(len(norm_rows)):
        for j in range(i + 1, len(norm_rows)):
            ai, bi, ci = norm_rows[i]
            aj, bj, cj = norm_rows[j]
            u, v = ai - aj, bi - bj
            if abs(u) + abs(v) > 1e-12:
                lines.append((u, v, ci - cj))
    best = None
    tol_f = 1e-9 * max(1.0, fmax)
    tol_m = 1e-9 * max(1.0, mmax)
    for i in range(len(lines)):
        u1, v1, w1 = lines[i]
        for j in range(i + 1, len(lines)):
            u2, v2, w2 = lines[j]
            det = u1 * v2 - u2 * v1
            if abs(det) < 1e-14:
                continue
            fpt = (w1 * v2 - w2 * v1) / det
            mpt = (u1 * w2 - u2 * w1) / det
            if fpt < -tol_f or fpt > fmax + tol_f or mpt < -mmax - tol_m or mpt > mmax + tol_m:
                continue
            fpt = min(max(fpt, 0.0), fmax)
            mpt = min(max(mpt, -mmax), mmax)
            worst = min(a * fpt + b * mpt - c for a, b, c in norm_rows)
            dist = (fpt - thrust_cmd_n) ** 2 + mpt * mpt
            key = (worst, -dist)
            if best is None or key[0] > best[0][0] + 1e-12 or (abs(key[0] - best[0][0]) <= 1e-12 and key[1] > best[0][1]):
                best = (key, fpt, mpt)
    assert best is not None  # the box corners always exist
    return best[1], best[2], best[0][0]


# --- rows that cannot bind -------------------------------------------------------------------------------
# The one place that decides which CBF rows a solver may ignore. Both uses rest on the same bound: a row's
# smallest value over the input box [0, F_max] × [−M_max, M_max] is min(a_f, 0) F_max − |a_m| M_max; a row whose
# box minimum exceeds its right-hand side holds at every input in the box, so ignoring it leaves the feasible
# set, hence the QP's solution, unchanged (the controller still verifies every row on the input returned).
# - screen_rows (the controller's vectorised path, many obstacles): rows with relative room _SCREEN_REL are
#   left out of the problem, so every backend solves a smaller one.
# - OsqpBackend.solve (every row, normalised): rows with room > 1 keep their place (OSQP's sparsity pattern is
#   fixed per row count) but get the lower bound −∞: ADMM converges worse with a huge bound that cannot bind.

# A row is left out of the QP only if its smallest value over the whole input box exceeds its right-hand side
# by this much (relative to 1 + |rhs| + |that minimum|, far above the round-off of evaluating the row): it then
# holds, with room, at whatever input in the box the QP returns.
_SCREEN_REL = 1e-9
_OSQP_UNBIND_ROOM = 1.0  # normalised rows: room above which OSQP gets l = −∞ for the row


def _box_minimum(a_f: float, a_m: float, lim: QPLimits) -> float:
    """min over the input box of a_f F + a_m M (one row)."""
    return (a_f * lim.max_thrust_n if a_f < 0.0 else 0.0) - abs(a_m) * lim.max_moment_nm


def _box_minima(a_f: np.ndarray, a_m: np.ndarray, lim: QPLimits) -> np.ndarray:
    """:func:`_box_minimum` of every row (in place on new arrays: this runs every step)."""
    box_min = np.minimum(a_f, 0.0)
    box_min *= lim.max_thrust_n
    t = np.abs(a_m)
    t *= lim.max_moment_nm
    box_min -= t
    return box_min


def screen_rows(rows: RowArray, lim: QPLimits) -> RowArray:
    """The rows that might bind somewhere in the box [0, F_max] × [−M_max, M_max]; the others hold for every
    input in the box (min over the box of a_f F + a_m M exceeds rhs with room) and are left out. Exact: the
    QP's feasible set, hence its solution, is unchanged. The caller still verifies every row."""
    af, am, rhs = rows.a_f, rows.a_m, rows.rhs
    box_min = _box_minima(af, am, lim)
    # tolerance ε (1 + |rhs| + |box_min|) ≤ ε (1 + 2|rhs| + |box_min − rhs|): dropping needs box_min − rhs > 0,
    # so "(1 − ε)(box_min − rhs) > ε (1 + 2|rhs|)" is a sufficient (cheaper) test
    diff = box_min - rhs
    t = np.abs(rhs)
    t *= 2.0 * _SCREEN_REL
    keep = diff * (1.0 - _SCREEN_REL) <= t + _SCREEN_REL
    if keep.all():
        return rows
    return RowArray.from_arrays(af[keep], am[keep], rhs[keep])


class DaqpBackend:
    """DAQP (dense dual active set, exact to round-off). CBF rows are normalised to unit norm."""

    name = "daqp"

    def __init__(self, lim: QPLimits, *, primal_tol: float = 1e-12, iter_limit: int = 1000) -> None:
        import daqp  # imported here so that a missing backend fails only when it is chosen

        self._daqp = daqp
        self.lim = lim
        self._H = np.diag([lim.lambda1, 1.0, lim.lambda2]).astype(float)
        self._f = np.zeros(3)
        self._settings = {"primal_tol": primal_tol, "iter_limit": iter_limit}
        self._shapes: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def _buffers(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        buf = self._shapes.get(k)
        if buf is None:
            lim = self.lim
            A = np.zeros((1 + k, 3))
            A[0, 2] = -1.0
            bu = np.full(3 + 1 + k, _INF)
            bl = np.full(3 + 1 + k, -_INF)
            bu[0], bl[0] = lim.max_thrust_n, 0.0
            bu[1], bl[1] = lim.max_moment_nm, -lim.max_moment_nm
            sense = np.zeros(3 + 1 + k, dtype=np.int32)
            buf = (A, bu, bl, sense)
            self._shapes[k] = buf
        return buf

    def set_limits(self, lim: QPLimits) -> None:
        """New bounds F_max, M_max (the weights must not change): every cached problem shape follows."""
        if (lim.lambda1, lim.lambda2) != (self.lim.lambda1, self.lim.lambda2):
            raise ValueError("set_limits changes the bounds only, not the weights")
        self.lim = lim
        for _A, bu, bl, _sense in self._shapes.values():
            bu[0] = lim.max_thrust_n
            bu[1], bl[1] = lim.max_moment_nm, -lim.max_moment_nm

    def solve(self, problem: OrientationProblem) -> QPSolution:
        rows = problem.rows
        k = len(rows)
        A, bu, bl, sense = self._buffers(k)
        self._f[0] = -self.lim.lambda1 * problem.thrust_cmd_n
        A[0, 1] = problem.clf_m
        bu[3] = problem.clf_rhs
        if k and isinstance(rows, RowArray):
            n = np.hypot(rows.a_f, rows.a_m)
            n = np.where(n > 1e-12, n, 1.0)
            A[1:, 0] = rows.a_f / n
            A[1:, 1] = rows.a_m / n
            np.maximum(rows.rhs / n, -_INF, out=bl[4:])
        elif k:
            # element by element: for a few rows, a numpy element store (~0.1 µs) is far cheaper than turning a
            # list of pairs into an array slice (~1.5 µs at k = 3); the same values either way
            for i, r in enumerate(rows, 1):
                a_f, a_m, rhs = r
                n = math.hypot(a_f, a_m)
                if not n > 1e-12:
                    n = 1.0
                A[i, 0] = a_f / n
                A[i, 1] = a_m / n
                lo = rhs / n
                bl[3 + i] = -_INF if -_INF > lo else lo  # max(lo, −∞), NaN kept as max() keeps it
        sense[:] = 0
        x, _fval, flag, info = self._daqp.solve(self._H, self._f, A, bu, bl, sense, **self._settings)
        if flag == 1:
            status = QPStatus.SOLVED
        elif flag == -1:
            status = QPStatus.INFEASIBLE
        else:
            status = QPStatus.FAILED
        return QPSolution(float(x[0]), float(x[1]), float(x[2]), status, int(info["iterations"]), f"daqp:{flag}")


class OsqpBackend:
    """OSQP set up once per number of CBF rows (fixed sparsity), updated and warm-started every step.

    OSQP 1.1's C polish routine prints "Polishing not needed ..." to the process's stdout, whatever
    ``verbose`` says, whenever it finds no active constraint. To keep the output clean, and to polish every
    solve, the problem carries a pinned dummy variable ζ: cost ½ζ² + ζ with the equality row ζ = 0. Its
    multiplier is −1 at every optimum, so that row is always in the active set; ζ = 0 exactly and it does not
    touch (F, M, δ).
    """

    name = "osqp"

    def __init__(self, lim: QPLimits, settings: OsqpSettings | None = None) -> None:
        import osqp
        from scipy import sparse

        self._osqp = osqp
        self._sparse = sparse
        self.lim = lim
        self.settings = settings or OsqpSettings()
        self._solvers: dict[int, tuple[object, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    @staticmethod
    def _pattern(k: int) -> tuple[np.ndarray, np.ndarray]:
        # Rows: 0 F bound, 1 M bound, 2 CLF, 3..3+k-1 CBF, 3+k the pin ζ = 0. Stored entries in CSC order:
        #   col F: row 0, CBF rows;  col M: row 1, row 2, CBF rows;  col δ: row 2;  col ζ: row 3+k.
        cbf = [3 + i for i in range(k)]
        indices = [0] + cbf + [1, 2] + cbf + [2] + [3 + k]
        indptr = [0, 1 + k, 3 + 2 * k, 4 + 2 * k, 5 + 2 * k]
        return np.array(indices, dtype=np.int64), np.array(indptr, dtype=np.int64)

    def _solver(self, k: int):
        entry = self._solvers.get(k)
        if entry is None:
            lim = self.lim
            sp = self._sparse
            P = sp.csc_matrix(
                (np.array([lim.lambda1, 1.0, lim.lambda2, 1.0]), np.arange(4), np.arange(5)), shape=(4, 4)
            )
            indices, indptr = self._pattern(k)
            # placeholder values (non-zero CBF entries so the first factorisation sees the full pattern);
            # the real values arrive with each update
            ax = np.concatenate([[1.0], np.ones(k), [1.0, 1.0], np.ones(k), [-1.0], [1.0]])
            A = sp.csc_matrix((ax, indices, indptr), shape=(4 + k, 4))
            l = np.concatenate([[0.0, -lim.max_moment_nm, -_INF], np.full(k, -_INF), [0.0]])
            u = np.concatenate([[lim.max_thrust_n, lim.max_moment_nm, _INF], np.full(k, _INF), [0.0]])
            s = self.settings
            solver = self._osqp.OSQP()
            solver.setup(
                P, np.array([0.0, 0.0, 0.0, 1.0]), A, l, u,
                eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter, polishing=s.polish,
                polish_refine_iter=s.polish_refine_iter, rho=s.rho, adaptive_rho=s.adaptive_rho,
                warm_starting=True, verbose=False,
            )
            entry = (solver, ax.copy(), l, u, np.array([0.0, 0.0, 0.0, 1.0]))
            self._solvers[k] = entry
        return entry

    def set_limits(self, lim: QPLimits) -> None:
        """New bounds F_max, M_max (the weights must not change): every cached solver follows at its next
        solve (l and u are passed with every update)."""
        if (lim.lambda1, lim.lambda2) != (self.lim.lambda1, self.lim.lambda2):
            raise ValueError("set_limits changes the bounds only, not the weights")
        self.lim = lim
        for _solver, _ax, l, u, _q in self._solvers.values():
            l[1] = -lim.max_moment_nm
            u[0], u[1] = lim.max_thrust_n, lim.max_moment_nm

    def solve(self, problem: OrientationProblem) -> QPSolution:
        rows = problem.rows
        k = len(rows)
        solver, ax, l, u, q = self._solver(k)
        q[0] = -self.lim.lambda1 * problem.thrust_cmd_n
        ax[2 + k] = problem.clf_m  # col M, row 2
        for i, r in enumerate(rows):
            n = math.hypot(r.a_f, r.a_m)
            if not n > 1e-12:
                n = 1.0
            af = r.a_f / n
            am = r.a_m / n
            ax[1 + i] = af
            ax[3 + k + i] = am
            lo = r.rhs / n
            # a row with room at every input in the box: its bound unbound (see "rows that cannot bind")
            l[3 + i] = -_INF if lo < _box_minimum(af, am, self.lim) - _OSQP_UNBIND_ROOM else lo
        u[2] = problem.clf_rhs
        solver.update(q=q, l=l, u=u, Ax=ax)
        res = solver.solve(raise_error=False)
        info = res.info
        sv = info.status_val
        SS = self._osqp.SolverStatus
        if sv == SS.OSQP_SOLVED:
            status = QPStatus.SOLVED
        elif sv in (SS.OSQP_PRIMAL_INFEASIBLE, SS.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            status = QPStatus.INFEASIBLE
        else:
            status = QPStatus.FAILED
        x = res.x
        if x is None or len(x) != 4:
            return QPSolution(math.nan, math.nan, math.nan, QPStatus.FAILED, int(info.iter), f"osqp:{info.status}")
        return QPSolution(float(x[0]), float(x[1]), float(x[2]), status, int(info.iter),
                          f"osqp:{info.status}:polish={info.status_polish}")


BACKENDS = ("daqp", "osqp")


def make_backend(name: str, lim: QPLimits, osqp_settings: OsqpSettings | None = None) -> QPBackend:
    if name == "daqp":
        return DaqpBackend(lim)
    if name == "osqp":
        return OsqpBackend(lim, osqp_settings)
    raise ValueError(f"QP backend {name!r}: unknown (allowed: {', '.join(BACKENDS)})")
