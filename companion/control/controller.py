"""The sequential CLF-CBF-QP controller (math.md): position level in closed form, then the orientation-level
QP in (F, M, δ) with one hard CBF row per obstacle, every solve verified, a safety-first fallback.

Pure: the caller passes the time ``t_s`` (vehicle time) and measures compute time itself.

Safety-first fallback (used when the QP is infeasible, the solver fails, or its answer does not verify):
the input inside the bounds that maximises the worst normalised CBF margin
``min_j (A_F,j F + A_M,j M − rhs_j)/|(A_F,j, A_M,j)|`` (exact: a certified simplex, or vertex enumeration
for ≤ 3 rows; see ``qp.max_min_margin``). It is never the nominal input and never a solver's unverified iterate. A worst margin
< 0 proves infeasibility (status INFEASIBLE); a margin ≥ 0 means the rows could be met and the solver failed
(status UNVERIFIED; the fallback input meets every row). Without CBF rows (the baseline) the fallback is the
exact closed-form solution of the row-free QP.

Many obstacles (``vectorize_from_k``, default ``VECTORIZE_FROM_K``): barrier terms, rows and the residual check
run with numpy across obstacles (``barrier_vec.BarrierBank``), and rows that hold everywhere in the input box are
left out of the QP (``screen_rows``: exact, the QP's solution is unchanged; every row is still verified on the
returned input and counted in the residual). If every row is screened out, the QP is the row-free one and is
solved in closed form.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple, Sequence

import numpy as np

from companion.control.barrier import AugmentedBarrier, BarrierTerms, ObstacleState, position_barrier_row
from companion.control.barrier_vec import BarrierBank
from companion.control.escape import BIND_TOL, Escape
from companion.control.position import PositionResult, filter_position_force, solve_position_qp
from companion.control.qp import (
    CbfRow,
    OrientationProblem,
    QPLimits,
    QPStatus,
    RowArray,
    make_backend,
    max_min_margin,
    screen_rows,
    solve_without_cbf,
)
from companion.control.reference import RefSample
from companion.control.spec import BarrierConfig
from companion.control.settings import ControllerConfig, controller_config_problems
from companion.model.angles import wrap_angle_rad
from companion.model.params import ModelParams


class StartupError(ValueError):
    """The controller cannot start safely from this state (names the obstacle and the failing value)."""


class StepStatus(enum.Enum):
    SOLVED = "solved"  # the QP solved and every CBF row verified to the residual tolerance
    INFEASIBLE = "infeasible"  # no input within the bounds meets every CBF row; fallback applied
    UNVERIFIED = "unverified"  # the solver failed or its answer did not verify; fallback applied


class StepResult(NamedTuple):
    """One step's input and its evidence (a NamedTuple: immutable and cheap to build in the hot loop)."""

    thrust_n: float
    moment_nm: float
    status: StepStatus
    fallback: bool
    h: tuple[float, ...]  # ĥ per obstacle, in the order given
    g_hat: tuple[float, ...]  # ĝ per obstacle
    max_cbf_residual: float  # max_j max(0, rhs_j − (A_F,j F + A_M,j M)) for the input returned
    min_cbf_margin: float  # min_j (A_F,j F + A_M,j M − rhs_j) (inf without rows)
    clf_slack: float  # δ of the input returned: max(0, CLF row at this M)
    theta_c_rad: float
    theta_rate_c_rad_s: float
    thrust_cmd_n: float  # F_c from the position level
    tilt_clipped: bool
    position_clf: float  # V̂
    orientation_clf: float  # V_θ
    qp_iterations: int
    qp_raw_status: str
    stall: int = 0  # 1 while a stall of the position level is being handled (control.escape)
    position_barrier: int = 0  # 1 when the position level's barrier changed f* (cbf.position_barrier; math.md)


class SequentialController:
    """Both levels of the paper's controller, with per-obstacle barriers in the order of ``barriers``.

    ``cbf_enabled=False`` gives the baseline: the same two levels and bounds without the CBF rows (ĥ and ĝ
    are still evaluated and reported).
    """

    def __init__(
        self,
        model: ModelParams,
        config: ControllerConfig,
        barriers: Sequence[BarrierConfig],
        cbf_enabled: bool = True,
        *,
        backend: str | None = None,
        vectorize_from_k: int | None = None,
        screen_rows: bool = True,
        ground_y_m: float | None = None,
    ) -> None:
        problems = controller_config_problems(config)
        if problems:
            key, value, problem, allowed = problems[0]
            raise ValueError(f"controller config {key} = {value!r}: {problem} (allowed: {allowed})")
        self.model = model
        self.config = config
        self.cbf_enabled = bool(cbf_enabled)
        cb = config.cbf
        if not (cb.a > 0.0 and cb.gamma_b > 0.0 and cb.gamma_h > 0.0):
            raise ValueError(f"cbf: a = {cb.a}, gamma_b = {cb.gamma_b}, gamma_h = {cb.gamma_h}: all must be > 0")
        self.barriers = tuple(AugmentedBarrier(b, model, cb.gamma_h) for b in barriers)
        # many obstacles: barrier terms, rows and verification with numpy across obstacles (same formulas);
        # rows that hold everywhere in the input box are left out of the QP (still verified and counted)
        self.vectorize_from_k = VECTORIZE_FROM_K if vectorize_from_k is None else int(vectorize_from_k)
        self.screen_rows = bool(screen_rows)
        self._bank = (BarrierBank(self.barriers) if len(self.barriers) >= max(1, self.vectorize_from_k) else None)
        self._lim = QPLimits(config.orientation.lambda1, config.orientation.lambda2, model.max_thrust_n,
                             model.max_moment_nm)
        self.backend_name = backend or config.qp.backend
        self.backend = make_backend(self.backend_name, self._lim, config.qp.osqp)
        self._tol = config.qp.residual_tol
        self._analytic_rate = config.orientation.theta_rate_c_source == "analytic"
        self._rhs_cubic = cb.row_form == "reciprocal" and cb.a == 1.0  # |ĥ|^(2a+1) sign(ĥ) = ĥ³
        self._pow = 2.0 * cb.a + 1.0
        self._gb_over_a = cb.gamma_b / cb.a
        # added to every row's right-hand side (cbf.robust_margin, units of ĥ̇; 0: the paper's row)
        self._margin = float(cb.robust_margin)
        # the position level's barrier filter (cbf.position_barrier; math.md, "The position level's barrier")
        self._position_barrier = self.cbf_enabled and bool(cb.position_barrier) and bool(self.barriers)
        # deadlock detection and escape: changes only the reference of the position level (docs/deadlock.md)
        # constants the step reads, as plain attributes (config and model are frozen): attribute chains through
        # the config objects cost more than the arithmetic they feed
        self._gains = config.position
        og = config.orientation
        self._J = model.inertia_kg_m2
        self._k2 = og.k2
        self._eps2 = og.eps2
        self._eta2 = og.eta2
        self._tau_s = og.theta_rate_filter_tau_s
        self._weight_n = model.mass_kg * model.gravity_m_s2  # m g, as the position level computes it
        self._gamma_h = cb.gamma_h
        self.escape = Escape(config.escape, [(b.beta, b.sigma_k1 if b.kind != "none" else 0.0) for b in self.barriers],
                             ground_y_m)
        self.reset()

    # -- actuator envelope ---------------------------------------------------------------------------
    @property
    def envelope(self) -> tuple[float, float]:
        """(F_max, M_max) the QP and the fallback use now."""
        return self._lim.max_thrust_n, self._lim.max_moment_nm

    def set_envelope(self, max_thrust_n: float, max_moment_nm: float) -> None:
        """F_max and M_max for the next steps (the QP's bounds, the fallback's box, the row screening): what
        the link can deliver now (thrust map, hover estimate, tilt compensation), never above the model's
        limits. Raises ValueError on a non-finite or non-positive value (the caller keeps the last one)."""
        f, m = float(max_thrust_n), float(max_moment_nm)
        if not (math.isfinite(f) and math.isfinite(m) and f > 0.0 and m > 0.0):
            raise ValueError(f"actuator envelope F_max = {f!r} N, M_max = {m!r} N m: must be finite and > 0")
        f = min(f, self.model.max_thrust_n)
        m = min(m, self.model.max_moment_nm)
        lim = self._lim
        if f == lim.max_thrust_n and m == lim.max_moment_nm:
            return
        self._lim = lim._replace(max_thrust_n=f, max_moment_nm=m)
        self.backend.set_limits(self._lim)

    # -- state ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the θ̇_c filter and the counters (call at mission start or after a gap)."""
        self._prev_t: float | None = None
        self._prev_theta_c = 0.0
        self._theta_rate_c = 0.0
        self._prev_thrust_n = 0.0  # the thrust last returned (the analytic θ̇_c assumes it is being applied)
        self.counts = {"steps": 0, "solved": 0, "infeasible": 0, "unverified": 0, "fallback": 0, "tilt_clipped": 0,
                       "position_barrier": 0}
        self.escape.reset()  # its counters: escape.stall_events, escape.stall_steps

    # -- checks --------------------------------------------------------------------------------------
    def _check_obstacles(self, obstacles: Sequence[ObstacleState]) -> None:
        if len(obstacles) != len(self.barriers):
            raise ValueError(f"got {len(obstacles)} obstacle states for {len(self.barriers)} barriers "
                             "(one BarrierConfig per obstacle, same order)")

    def check_start(self, t_s: float, state: Sequence[float], obstacles: Sequence[ObstacleState]) -> None:
        """Raise StartupError naming the obstacle if ĝ(0) < 0 or ĥ(0) ≤ 0, or σ's rules fail for it."""
        self._check_obstacles(obstacles)
        x = _as_state(state)
        for bar, ob in zip(self.barriers, obstacles):
            for key, value, problem, allowed in bar.problems(ob.radius_m):
                raise StartupError(f"obstacle {ob.id!r}: barrier {key} = {value!r}: {problem} (allowed: {allowed})")
            t = bar.terms(x, ob)
            if not t.g_hat >= 0.0:
                raise StartupError(
                    f"obstacle {ob.id!r}: at t = {t_s:.3f} s the augmented barrier g_hat = {t.g_hat:.6g} < 0 "
                    f"(|r|^2 - beta b^2 - sigma(s); need >= 0): start farther from it or reduce beta/sigma.k1")
            if not t.h > 0.0:
                raise StartupError(
                    f"obstacle {ob.id!r}: at t = {t_s:.3f} s h_hat = {t.h:.6g} <= 0 (gamma_h*g_hat + g_hat_dot; "
                    f"g_hat = {t.g_hat:.6g}, g_hat_dot = {t.g_hat_dot:.6g}; need > 0): the start moves toward it "
                    "too fast for gamma_h")

    # -- the step ------------------------------------------------------------------------------------
    def barrier_terms(self, state: Sequence[float], obstacles: Sequence[ObstacleState]) -> list[BarrierTerms]:
        x = _as_state(state)
        return [b.terms(x, o) for b, o in zip(self.barriers, obstacles)]

    def cbf_rhs(self, h: float, c: float) -> float:
        """The right-hand side of one CBF row: −C − (γ_B/a) sign(ĥ)|ĥ|^(2a+1) (reciprocal) or −C − γ_B ĥ,
        plus ``cbf.robust_margin``."""
        if self._rhs_cubic:
            return -c - self._gb_over_a * h * h * h + self._margin
        if self.config.cbf.row_form == "reciprocal":
            return -c - self._gb_over_a * math.copysign(abs(h) ** self._pow, h) + self._margin
        return -c - self.config.cbf.gamma_b * h + self._margin

    def _cbf_rhs_array(self, h: np.ndarray, c: np.ndarray) -> np.ndarray:
        """:meth:`cbf_rhs` on arrays."""
        if self._rhs_cubic:
            return -c - self._gb_over_a * (h * h * h) + self._margin
        if self.config.cbf.row_form == "reciprocal":
            return -c - self._gb_over_a * np.copysign(np.abs(h) ** self._pow, h) + self._margin
        return -c - self.config.cbf.gamma_b * h + self._margin

    def _filter_position(self, pos: PositionResult, px: float, py: float, vx: float, vy: float, st: float, ct: float,
                         obstacles: Sequence[ObstacleState], terms, pre=None) -> PositionResult:
        """The position level's barrier (math.md): for each obstacle j whose ĥ_j decays under zero input (C_j < 0)
        while the thrust vector the position level asks for, T* = f* + m g e_y, has no component away from it
        (r_j·T* ≤ 0), the row of the plain barrier's second-order CBF (pole −γ_h twice) on the net force; f* is
        replaced by the nearest force that meets these rows. ``terms``: C_j per obstacle (a list, or the
        array of the vectorised path, with ``pre`` = ``BarrierBank.prepare(obstacles)``: then the two tests run
        with numpy across obstacles, the same operations on the same doubles). (The scalar path runs the same
        tests inline in :meth:`step`.)"""
        model = self.model
        m = model.mass_kg
        tx = pos.force_n[0]
        ty = pos.force_n[1] + self._weight_n
        gamma = self._gamma_h
        if pre is not None:
            # C_j < 0 and r_j·T* ≤ 0, across obstacles (a Python loop over 64 array elements costs ~10 µs)
            neg = np.flatnonzero(terms < 0.0)
            if not neg.size:
                return pos
            dot = (px - pre.cx[neg]) * tx + (py - pre.cy[neg]) * ty
            candidates = neg[~(dot > 0.0)].tolist()
        else:
            candidates = []
            for j, ob in enumerate(obstacles):
                c_j = float(terms[j])
                if not c_j < 0.0:
                    continue
                cx, cy = ob.center_m
                if (px - cx) * tx + (py - cy) * ty > 0.0:
                    continue
                candidates.append(j)
        rows = []
        for j in candidates:
            r = position_barrier_row(px, py, vx, vy, obstacles[j], self.barriers[j].beta, gamma, m)
            rows.append((r.n_x, r.n_y, r.rhs))
        if not rows:
            return pos
        out = filter_position_force(pos, rows, st, ct, self._gains, model)
        if out is not pos:
            self.counts["position_barrier"] += 1
        return out

    # Long on purpose (like solve_position_qp): the whole step on plain floats, run every control period. Helper
    # methods per stage cost a call and a result tuple each, and at k = 3 the step is ~25 µs; the stages are
    # marked 1.-5. as math.md orders them.
    def step(self, t_s: float, state: Sequence[float], ref: RefSample, obstacles: Sequence[ObstacleState]) -> StepResult:
        """One control step at time ``t_s`` (s, the reference's clock).

        Raises ValueError, before anything is solved, on a non-finite time, state, reference or obstacle
        (the caller holds its last safe action; nothing derived from a NaN is ever returned).
        """
        x = _as_state(state)
        if not math.isfinite(t_s):
            raise ValueError(f"t_s = {t_s!r}: must be finite")
        barriers = self.barriers
        if len(obstacles) != len(barriers):
            self._check_obstacles(obstacles)
        px, py, th, vx, vy, theta_rate = x
        st = math.sin(th)
        ct = math.cos(th)
        model = self.model
        cbf_enabled = self.cbf_enabled
        esc = self.escape
        # 1. position level: the closed-form QP on the reference (the escape's, while it handles a stall); with
        # the analytic θ̇_c source, the acceleration the thrust last returned gives
        if self._analytic_rate:
            a_thr = self._prev_thrust_n / model.mass_kg
            acc: tuple[float, float] | None = (a_thr * st, a_thr * ct - model.gravity_m_s2)
        else:
            acc = None
        if cbf_enabled:
            ref = esc.reference(t_s, px, py, ref, obstacles)
        pos = solve_position_qp(px, py, vx, vy, st, ct, ref, self._gains, model, acc)
        if not math.isfinite(pos.thrust_cmd_n + pos.theta_c_rad + pos.clf_value):
            raise ValueError(f"reference {ref!r} at t = {t_s!r} s: gives a non-finite position command")
        # 2. barriers: ĥ, ĝ and the CBF rows (all checked finite before the θ̇_c filter moves)
        if self._bank is None:
            terms = [b.terms_at(px, py, st, ct, vx, vy, theta_rate, o) for b, o in zip(barriers, obstacles)]
            # one pass: the finiteness check, ĥ and ĝ, the rows (cubic form), and 2b. the position level's barrier
            # (math.md; the test of _filter_position, inline: a dive onto an obstacle the orientation rows cannot
            # stop, rarely a row). Nothing here has a side effect before every obstacle has passed the check.
            pb = self._position_barrier
            if pb:
                tx = pos.force_n[0]
                ty = pos.force_n[1] + self._weight_n
            cubic_rows = cbf_enabled and self._rhs_cubic
            gba = self._gb_over_a
            margin = self._margin
            h_list = []
            g_list = []
            row_list = []
            prows = None
            for j, t in enumerate(terms):
                h = t.h
                c = t.c
                a_f = t.a_f
                a_m = t.a_m
                if not math.isfinite(h + a_f + a_m + c):
                    o = obstacles[j]
                    raise ValueError(f"obstacle {o.id!r}: non-finite barrier terms from {o!r}")
                h_list.append(h)
                g_list.append(t.g_hat)
                if cubic_rows:
                    row_list.append(CbfRow(a_f, a_m, -c - gba * h * h * h + margin))
                if pb and c < 0.0:
                    ob = obstacles[j]
                    cx, cy = ob.center_m
                    if (px - cx) * tx + (py - cy) * ty <= 0.0:
                        r = position_barrier_row(px, py, vx, vy, ob, barriers[j].beta, self._gamma_h, model.mass_kg)
                        if prows is None:
                            prows = []
                        prows.append((r.n_x, r.n_y, r.rhs))
            h_vals = tuple(h_list)
            g_vals = tuple(g_list)
            if not cbf_enabled:
                rows = ()
            elif cubic_rows:
                rows = tuple(row_list)
            else:
                cbf_rhs = self.cbf_rhs  # (|ĥ|^(2a+1) may overflow: only after every obstacle passed the check)
                rows = tuple([CbfRow(t.a_f, t.a_m, cbf_rhs(t.h, t.c)) for t in terms])
            qp_rows = rows
            if prows is not None:
                out = filter_position_force(pos, prows, st, ct, self._gains, model)
                if out is not pos:
                    self.counts["position_barrier"] += 1
                    pos = out
        else:
            pre = self._bank.prepare(obstacles)  # type: ignore[union-attr]
            h_vals, g_vals, rows, qp_rows, c_vals = self._rows_vector(px, py, st, ct, vx, vy, theta_rate, obstacles,
                                                                      pre)
            if self._position_barrier:
                pos = self._filter_position(pos, px, py, vx, vy, st, ct, obstacles, c_vals, pre)
        # 3. orientation level: θ̇_c (the position level's analytic rate, or the wrapped finite difference of
        # successive θ_c through a first-order low-pass, θ̈_c = 0), the orientation CLF V_θ and its row:
        # e = θ − θ_c, ė = θ̇ − θ̇_c, V_θ = ½ J ė² + ½ k₂ e² + ε₂ e ė, row −(ė + ε₂ e / J) M − δ ≤ −(k₂ e ė + ε₂ ė² + η₂ V_θ)
        theta_c = pos.theta_c_rad
        if self._analytic_rate:
            theta_rate_c = pos.theta_c_rate_rad_s
        else:
            prev_t = self._prev_t
            if prev_t is not None and t_s > prev_t:
                dt = t_s - prev_t
                raw = wrap_angle_rad(theta_c - self._prev_theta_c) / dt
                self._theta_rate_c += dt / (self._tau_s + dt) * (raw - self._theta_rate_c)
            theta_rate_c = self._theta_rate_c
        self._prev_t = t_s
        self._prev_theta_c = theta_c
        J = self._J
        k2 = self._k2
        eps2 = self._eps2
        e = wrap_angle_rad(th - theta_c)
        ed = theta_rate - theta_rate_c
        v_theta = 0.5 * J * ed * ed + 0.5 * k2 * e * e + eps2 * e * ed
        clf_m = -(ed + eps2 * e / J)
        clf_rhs = -(k2 * e * ed + eps2 * ed * ed + self._eta2 * v_theta)
        # 4. the QP, verified on the input returned, or the safety-first fallback
        problem = OrientationProblem(pos.thrust_cmd_n, clf_m, clf_rhs, qp_rows)
        F, M, status, worst, sol = self._solve_verified(problem, rows)
        # 5. the evidence: δ of the input actually returned (after the clip or the fallback), not the solver's
        # (the smallest δ with which the CLF row holds for this M), the residual, the escape's and our counts
        slack = clf_m * M - clf_rhs
        if slack < 0.0:
            slack = 0.0
        residual = -worst if worst < 0.0 else 0.0
        self._prev_thrust_n = F
        if cbf_enabled:  # (without CBF rows the escape is never asked for a reference: nothing to observe)
            esc.observe(worst <= BIND_TOL)
        c = self.counts
        c["steps"] += 1
        if status is StepStatus.SOLVED:
            c["solved"] += 1
            fallback = False
        else:
            c[status.value] += 1
            c["fallback"] += 1
            fallback = True
        tilt_clipped = pos.tilt_clipped
        if tilt_clipped:
            c["tilt_clipped"] += 1
        return StepResult(
            F, M, status, fallback, h_vals, g_vals, residual, worst, slack, theta_c, theta_rate_c,
            pos.thrust_cmd_n, tilt_clipped, pos.clf_value, v_theta, sol.iterations, sol.raw_status,
            1 if esc.stalled else 0, 1 if pos.barrier_filtered else 0,
        )

    def _rows_vector(self, px: float, py: float, st: float, ct: float, vx: float, vy: float, theta_rate: float,
                     obstacles: Sequence[ObstacleState], pre=None) -> tuple[tuple, tuple, RowArray | tuple, RowArray | tuple, np.ndarray]:
        """:meth:`_rows_scalar` with numpy across obstacles (``BarrierBank``); the rows that hold everywhere in
        the input box are left out of the QP's (``screen_rows``). ``pre``: ``BarrierBank.prepare(obstacles)``."""
        arr = self._bank.terms_at(px, py, st, ct, vx, vy, theta_rate,  # type: ignore[union-attr]
                                  obstacles if pre is None else pre)
        # one product: any NaN or ±inf among the terms makes it NaN or ±inf (none can mask another)
        if not math.isfinite(float((arr.h + arr.c) @ (arr.a_f + arr.a_m))):
            bad = ~np.isfinite(arr.h + arr.a_f + arr.a_m + arr.c)
            if not bad.any():
                bad = np.abs(arr.h) + np.abs(arr.c) + np.abs(arr.a_f) + np.abs(arr.a_m) > 1e150  # overflow
            o = obstacles[int(np.flatnonzero(bad)[0])]
            raise ValueError(f"obstacle {o.id!r}: non-finite barrier terms from {o!r}")
        h_vals = tuple(arr.h.tolist())
        g_vals = tuple(arr.g_hat.tolist())
        if not self.cbf_enabled:
            return h_vals, g_vals, (), (), arr.c
        rows = RowArray.from_arrays(arr.a_f, arr.a_m, self._cbf_rhs_array(arr.h, arr.c))
        return h_vals, g_vals, rows, (screen_rows(rows, self._lim) if self.screen_rows else rows), arr.c

    def _solve_verified(self, problem: OrientationProblem, rows) -> tuple[float, float, StepStatus, float, object]:
        """(F, M, status, worst CBF margin at (F, M), the solver's solution). The solver's answer, clipped at
        the bounds, if it solved and every row holds on it to the residual tolerance; otherwise the fallback:
        the max-min-margin input (INFEASIBLE when its worst margin is < 0, else UNVERIFIED), or without rows
        the row-free QP in closed form (UNVERIFIED)."""
        lim = self._lim
        if rows and not problem.rows:
            # every row holds everywhere in the box: the QP is exactly the row-free one, in closed form
            sol = solve_without_cbf(problem, lim)
        else:
            sol = self.backend.solve(problem)
        F = sol.thrust_n
        M = sol.moment_nm
        if sol.status is QPStatus.SOLVED and math.isfinite(F) and math.isfinite(M):
            # clip the solver's round-off at the bounds, then verify on the input actually returned
            # (the same values as min(max(F, 0), F_max) and min(max(M, −M_max), M_max), without two calls each)
            if F < 0.0:
                F = 0.0
            elif lim.max_thrust_n < F:
                F = lim.max_thrust_n
            m_max = lim.max_moment_nm
            if M < -m_max:
                M = -m_max
            elif m_max < M:
                M = m_max
            worst = _worst_margin(rows, F, M)
            if worst >= -self._tol:
                return F, M, StepStatus.SOLVED, worst, sol
        if rows:
            F, M, worst_norm = max_min_margin(rows, lim, problem.thrust_cmd_n)
            status = StepStatus.INFEASIBLE if worst_norm < 0.0 else StepStatus.UNVERIFIED
        else:
            fb = solve_without_cbf(problem, lim)
            F, M = fb.thrust_n, fb.moment_nm
            status = StepStatus.UNVERIFIED
        return F, M, status, _worst_margin(rows, F, M), sol


# From this many obstacles on, the controller evaluates barriers, rows and residuals with numpy (measured:
# bench_controller_case side by side, k = 8..24, all three layouts: the scalar path wins up to ~12 (far, near)
# and ~16 (active), numpy wins everywhere from 24 on; at k = 64 it is ≈ 3-4× faster).
VECTORIZE_FROM_K = 20

def _worst_margin(rows: Sequence[CbfRow], F: float, M: float) -> float:
    if type(rows) is not tuple and isinstance(rows, RowArray):  # (the ABC's isinstance costs more than the loop)
        if not len(rows):
            return math.inf
        return float((rows.a_f * F + rows.a_m * M - rows.rhs).min())
    worst = math.inf
    for r in rows:
        v = r.a_f * F + r.a_m * M - r.rhs
        if v < worst:
            worst = v
    return worst


def _as_state(state: Sequence[float]) -> tuple[float, float, float, float, float, float]:
    if hasattr(state, "tolist"):
        state = state.tolist()  # type: ignore[union-attr]
    if len(state) != 6:
        raise ValueError(f"state must have 6 entries (x, y, theta, vx, vy, theta_rate), got {len(state)}")
    x = (float(state[0]), float(state[1]), float(state[2]), float(state[3]), float(state[4]), float(state[5]))
    # one sum first: finite entries give a finite sum unless it overflows; then the entries one by one
    if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5]):
        for name, v in zip(("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s"), x):
            if not math.isfinite(v):
                raise ValueError(f"state {name} = {v!r}: must be finite")
    return x
