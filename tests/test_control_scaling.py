"""Brief D: the controller at many obstacles. The exact simplex fallback against the former vertex
enumeration (random, parallel, zero and infeasible rows), the vectorised barrier terms against the scalar
path (moving, accelerating, growing obstacles, k3 ≠ 0, mixed σ kinds), row screening, and the controller
returning the same input on either path."""

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from companion.config.scenario import BarrierConfig, SigmaConfig
from companion.control.barrier import AugmentedBarrier, ObstacleState
from companion.control.barrier_vec import BarrierBank
from companion.control.controller import SequentialController, StepStatus
from companion.control.lp import max_min_margin_lp
from companion.control.qp import (
    CbfRow,
    QPLimits,
    RowArray,
    max_min_margin,
    max_min_margin_enumeration,
    screen_rows,
)
from companion.control.reference import RefSample
from companion.control.settings import ControllerConfig

LIM = QPLimits(lambda1=1.0, lambda2=100.0, max_thrust_n=40.0, max_moment_nm=20.0)
CFG = ControllerConfig()
MODEL = CFG.model


def _random_rows(rng, k, kind):
    rows = []
    common = (rng.uniform(0, 40), rng.uniform(-20, 20))  # every "feasible" row admits this input
    for j in range(k):
        a = rng.normal(size=2) * [3.0, 2.0]
        if kind == "parallel" and j > 0 and rng.random() < 0.6:
            a = np.array(rows[int(rng.integers(j))][:2]) * rng.choice([1.0, -1.0, 2.5, 0.5])
        if kind == "zero" and rng.random() < 0.3:
            a = np.zeros(2) if rng.random() < 0.5 else np.array([0.0, rng.normal()])
        if kind == "feasible":
            rhs = float(a @ common) - abs(rng.normal())
        elif kind == "infeasible":
            rhs = max(a[0] * 40.0, 0.0) + abs(a[1]) * 20.0 + abs(rng.normal()) + 0.1  # above the row's box max
        else:
            rhs = rng.normal(scale=60)
        rows.append(CbfRow(float(a[0]), float(a[1]), float(rhs)))
    return rows


@pytest.mark.parametrize("kind", ["random", "parallel", "zero", "feasible", "infeasible"])
def test_fallback_matches_the_enumeration_it_replaces(kind):
    rng = np.random.default_rng({"random": 1, "parallel": 2, "zero": 3, "feasible": 4, "infeasible": 5}[kind])
    signs = set()
    for _ in range(300):
        k = int(rng.integers(1, 7))
        rows = _random_rows(rng, k, kind)
        fc = rng.uniform(0, 40)
        F, M, worst = _simplex(rows, fc)
        F0, M0, worst0 = max_min_margin_enumeration(rows, LIM, fc)
        assert worst == pytest.approx(worst0, abs=1e-9 * max(1.0, abs(worst0))), rows
        assert 0.0 <= F <= 40.0 and -20.0 <= M <= 20.0
        norms = [math.hypot(r.a_f, r.a_m) if math.hypot(r.a_f, r.a_m) > 1e-12 else 1.0 for r in rows]
        direct = min((r.a_f * F + r.a_m * M - r.rhs) / n for r, n in zip(rows, norms))
        assert direct == pytest.approx(worst, abs=1e-12 * max(1.0, abs(worst)))
        signs.add(worst0 >= 0.0)
    if kind == "feasible":
        assert signs == {True}
    elif kind == "infeasible":
        assert signs == {False}  # a row that no input in the box meets: the optimum is negative
    else:
        assert signs == {True, False}  # both outcomes exercised


def _simplex(rows, fc):
    arr = np.array(rows, dtype=float)
    n = np.hypot(arr[:, 0], arr[:, 1])
    n = np.where(n > 1e-12, n, 1.0)
    res = max_min_margin_lp(arr[:, 0] / n, arr[:, 1] / n, arr[:, 2] / n, 40.0, 20.0, fc)
    assert res.optimal
    return res.thrust_n, res.moment_nm, res.worst_margin


def test_fallback_breaks_ties_toward_the_nominal_thrust_and_zero_moment():
    # one row that needs F ≥ 50 N: every M on the edge F = F_max is optimal; the nearest to (F_c, 0) is M = 0
    F, M, worst = _simplex([CbfRow(1.0, 0.0, 50.0)], 10.0)
    assert (F, M, worst) == pytest.approx((40.0, 0.0, -10.0), abs=1e-10)
    # a wide feasible band M ≥ 5 with F free: the optimum t = margin at M = 20 (unique in M), F = F_c
    F, M, worst = _simplex([CbfRow(0.0, 1.0, 5.0)], 12.5)
    assert (F, M, worst) == pytest.approx((12.5, 20.0, 15.0), abs=1e-9)


@pytest.mark.timeout(60)
def test_fallback_at_many_rows_matches_an_lp_solver():
    rng = np.random.default_rng(7)
    for k in (16, 64, 256):
        for _ in range(10):
            rows = _random_rows(rng, k, "random" if rng.random() < 0.5 else "feasible")
            arr = np.array(rows)
            n = np.hypot(arr[:, 0], arr[:, 1])
            res = max_min_margin_lp(arr[:, 0] / n, arr[:, 1] / n, arr[:, 2] / n, 40.0, 20.0, 5.0)
            assert res.optimal
            assert res.pivots <= 2 * (k + 4)  # climbs vertex to vertex: at most the polytope's vertex count
            A_ub = np.column_stack((-arr[:, 0] / n, -arr[:, 1] / n, np.ones(k)))
            lp = linprog([0, 0, -1], A_ub=A_ub, b_ub=-arr[:, 2] / n, bounds=[(0, 40), (-20, 20), (None, None)],
                         method="highs")
            assert lp.status == 0
            assert res.worst_margin == pytest.approx(-lp.fun, abs=1e-8 * max(1.0, abs(lp.fun)))
            # same answer through the public function, from CbfRow tuples and from a RowArray
            a = max_min_margin(rows, LIM, 5.0)
            b = max_min_margin(RowArray(arr[:, 0], arr[:, 1], arr[:, 2]), LIM, 5.0)
            assert a == pytest.approx(b, abs=1e-12)


class _Mover:
    def __init__(self, rng, j):
        self.id = f"o{j}"
        self.c0 = rng.uniform(-4, 4, 2)
        self.v = rng.uniform(-1, 1, 2)
        self.a = rng.uniform(-1, 1, 2)
        self.b = rng.uniform(0.3, 1.2)
        self.bd = rng.uniform(-0.1, 0.1)
        self.bdd = rng.uniform(-0.1, 0.1)

    def state(self):
        return ObstacleState(self.id, tuple(self.c0), tuple(self.v), tuple(self.a), self.b, self.bd, self.bdd)


def _random_barriers(rng, k, kinds=("sigma1", "sigma2", "none")):
    bars = []
    for _ in range(k):
        beta = rng.uniform(1.2, 2.0)
        bars.append(BarrierConfig(beta, SigmaConfig(str(rng.choice(kinds)), rng.uniform(0.05, 0.3),
                                                    rng.uniform(0.3, 1.5), rng.uniform(0.0, 1.0))))
    return bars


@pytest.mark.parametrize("kinds", [("sigma1",), ("sigma2",), ("sigma1", "sigma2", "none")])
@pytest.mark.parametrize("motion", ["moving", "static"])
def test_vectorised_terms_equal_the_scalar_path(kinds, motion):
    rng = np.random.default_rng(21)
    for trial in range(30):
        k = int(rng.integers(1, 40))
        bars = [AugmentedBarrier(b, MODEL, rng.uniform(0.5, 3.0) if trial % 2 else 2.0)
                for b in _random_barriers(rng, k, kinds)]
        obs = [_Mover(rng, j).state() for j in range(k)]
        if motion == "static":
            obs = [ObstacleState(o.id, o.center_m, radius_m=o.radius_m) for o in obs]
        bank = BarrierBank(bars)
        for _ in range(5):
            x = (*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi), *rng.normal(0, 2, 2), rng.normal(0, 3))
            vec = bank.terms(x, obs)
            for j, (b, o) in enumerate(zip(bars, obs)):
                ref = b.terms(x, o)
                # C (and ĥ) are sums whose terms can cancel: relative to the size of what is summed, which the
                # magnitudes of all the terms (× g) bound
                size = MODEL.gravity_m_s2 * (1.0 + sum(abs(v) for v in ref))
                for name in ref._fields:
                    want = getattr(ref, name)
                    got = float(getattr(vec, name)[j])
                    if name in ("c", "h", "g_hat_dot", "g", "g_hat"):
                        tol = 1e-12 * size
                    elif name == "a_m":  # p σ'/J: in σ's tails 1 − tanh² amplifies one ulp of tanh; σ' ≤ k1 k2/2
                        tol = 1e-12 * max(abs(want), abs(ref.p) * b.sigma_k1 * b.sigma_k2_per_m / MODEL.inertia_kg_m2)
                    else:
                        tol = 1e-12 * max(abs(want), 1e-300)
                    assert abs(got - want) <= tol, (name, j, got, want)


def test_vectorised_cache_follows_new_obstacle_states():
    rng = np.random.default_rng(5)
    bars = [AugmentedBarrier(b, MODEL, 2.0) for b in _random_barriers(rng, 12)]
    bank = BarrierBank(bars)
    movers = [_Mover(rng, j) for j in range(12)]
    x = (0.1, 0.2, 0.3, 0.4, -0.5, 0.6)
    first = [m.state() for m in movers]
    h1 = bank.terms(x, first).h.copy()
    movers[3].c0 = movers[3].c0 + 0.5  # new states, same ids: the cache must not reuse the old arrays
    second = [m.state() for m in movers]
    h2 = bank.terms(x, second).h
    assert h2[3] != h1[3]
    assert h2[3] == pytest.approx(bars[3].terms(x, second[3]).h, rel=1e-12)
    np.testing.assert_array_equal(np.delete(h2, 3), np.delete(h1, 3))


def test_screening_drops_only_rows_that_hold_everywhere_in_the_box():
    rng = np.random.default_rng(9)
    corners = [(0.0, -20.0), (0.0, 20.0), (40.0, -20.0), (40.0, 20.0)]
    dropped_total = kept_total = 0
    for _ in range(200):
        k = 20
        af, am = rng.normal(size=(2, k)) * [[3.0], [2.0]]
        rhs = rng.normal(scale=150, size=k)
        kept = screen_rows(RowArray(af, am, rhs), LIM)
        kept_set = set(zip(kept.a_f.tolist(), kept.a_m.tolist(), kept.rhs.tolist()))
        for j in range(k):
            row_min = min(af[j] * F + am[j] * M for F, M in corners)  # a linear form's box minimum is at a corner
            if (af[j], am[j], rhs[j]) in kept_set:
                kept_total += 1
            else:
                dropped_total += 1
                assert row_min > rhs[j]  # it holds at every input in the box
            if row_min <= rhs[j]:
                assert (af[j], am[j], rhs[j]) in kept_set  # a row that can bind is never dropped
    assert dropped_total > 100 and kept_total > 100


def _controller_cases(rng, n_cases, k):
    for _ in range(n_cases):
        bars = _random_barriers(rng, k, ("sigma1", "sigma2"))
        bars = [BarrierConfig(b.beta, SigmaConfig(b.sigma.kind, 0.5 * (b.beta - 1) * 0.25, b.sigma.k2_per_m,
                                                  b.sigma.k3)) for b in bars]
        obs = []
        for j in range(k):
            m = _Mover(rng, j)
            ang = rng.uniform(0, 2 * math.pi)
            ring = rng.uniform(1.2, 4.0)
            obs.append(ObstacleState(m.id, (ring * math.cos(ang), ring * math.sin(ang)), tuple(m.v), tuple(m.a), 0.5,
                                     m.bd, m.bdd))
        x = (*rng.uniform(-0.3, 0.3, 2), rng.normal(0, 0.3), *rng.normal(0, 1.0, 2), rng.normal(0, 1.0))
        ref = RefSample(tuple(rng.uniform(-3, 3, 2)), (0.0, 0.0), (0.0, 0.0))
        yield bars, obs, x, ref


@pytest.mark.timeout(120)
@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_controller_returns_the_same_input_on_either_path(backend):
    rng = np.random.default_rng(33)
    statuses = set()
    for bars, obs, x, ref in _controller_cases(rng, 40, int(rng.integers(2, 30))):
        scalar = SequentialController(MODEL, CFG, bars, True, backend=backend, vectorize_from_k=10**9)
        vector = SequentialController(MODEL, CFG, bars, True, backend=backend, vectorize_from_k=1, screen_rows=False)
        screened = SequentialController(MODEL, CFG, bars, True, backend=backend, vectorize_from_k=1)
        assert scalar._bank is None and vector._bank is not None
        for t in (0.0, 0.004):
            a = scalar.step(t, x, ref, obs)
            b = vector.step(t, x, ref, obs)
            c = screened.step(t, x, ref, obs)
            assert a.status is b.status is c.status
            assert a.fallback == b.fallback == c.fallback
            assert (b.thrust_n, b.moment_nm) == pytest.approx((a.thrust_n, a.moment_nm), rel=1e-9, abs=1e-9)
            assert (c.thrust_n, c.moment_nm) == pytest.approx((a.thrust_n, a.moment_nm), rel=1e-7, abs=1e-7)
            assert b.h == pytest.approx(a.h, rel=1e-12, abs=1e-12)
            assert b.g_hat == pytest.approx(a.g_hat, rel=1e-12, abs=1e-12)
            assert c.max_cbf_residual <= 1e-9 or c.status is StepStatus.INFEASIBLE
            assert b.max_cbf_residual == pytest.approx(a.max_cbf_residual, abs=1e-9)
            statuses.add(a.status)
    assert StepStatus.SOLVED in statuses


def test_vectorised_path_reports_the_obstacle_with_non_finite_terms():
    bars = [BarrierConfig(1.5, SigmaConfig("sigma1", 0.3, 1.0, 0.0))] * 3
    ctrl = SequentialController(MODEL, CFG, bars, True, vectorize_from_k=1)
    obs = [ObstacleState("a", (5.0, 5.0)), ObstacleState("b", (5.0, float("nan"))), ObstacleState("c", (-5.0, 5.0))]
    with pytest.raises(ValueError, match="'b'.*non-finite"):
        ctrl.step(0.0, (0.0,) * 6, RefSample((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)), obs)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_rows_screened_out_everywhere_give_the_row_free_closed_form_and_are_still_verified(backend):
    k = 30
    bars = [BarrierConfig(1.5, SigmaConfig("sigma1", 0.3, 1.0, 0.0))] * k
    obs = [ObstacleState(f"o{j}", (40.0 * math.cos(j), 40.0 * math.sin(j))) for j in range(k)]
    x, ref = (0.1, -0.2, 0.05, 0.3, -0.1, 0.2), RefSample((0.5, 0.5), (0.0, 0.0), (0.0, 0.0))
    vec = SequentialController(MODEL, CFG, bars, True, backend=backend, vectorize_from_k=1)
    sca = SequentialController(MODEL, CFG, bars, True, backend=backend, vectorize_from_k=10**9)
    a, b = vec.step(0.0, x, ref, obs), sca.step(0.0, x, ref, obs)
    assert a.qp_raw_status == "closed_form" and b.qp_raw_status != "closed_form"
    assert a.status is b.status is StepStatus.SOLVED
    assert (a.thrust_n, a.moment_nm) == pytest.approx((b.thrust_n, b.moment_nm), abs=1e-7)
    # the screened rows were still checked: the reported margin is the true worst over all 30 rows
    assert a.min_cbf_margin == pytest.approx(b.min_cbf_margin, rel=1e-9)
    assert math.isfinite(a.min_cbf_margin) and a.min_cbf_margin > 0.0 and a.max_cbf_residual == 0.0


@pytest.mark.timeout(120)
def test_controller_fallback_at_64_active_obstacles_maximises_the_worst_margin():
    from companion.lab.bench import _synthetic_case

    obstacles, barriers, states = _synthetic_case(64, "active", 150, 0)
    ctrl = SequentialController(MODEL, CFG, barriers, True)
    ref = RefSample((0.5, 0.5), (0.0, 0.0), (0.0, 0.0))
    seen = 0
    for i, x in enumerate(states):
        r = ctrl.step(i * 0.004, x, ref, obstacles)
        if not r.fallback:
            assert r.max_cbf_residual <= 1e-9
            continue
        seen += 1
        t = ctrl.barrier_terms(x, obstacles)
        A = np.array([(b.a_f, b.a_m, ctrl.cbf_rhs(b.h, b.c)) for b in t])
        n = np.hypot(A[:, 0], A[:, 1])
        lp = linprog([0, 0, -1], A_ub=np.column_stack((-A[:, 0] / n, -A[:, 1] / n, np.ones(64))), b_ub=-A[:, 2] / n,
                     bounds=[(0, MODEL.max_thrust_n), (-MODEL.max_moment_nm, MODEL.max_moment_nm), (None, None)],
                     method="highs")
        got = float(np.min((A[:, 0] * r.thrust_n + A[:, 1] * r.moment_nm - A[:, 2]) / n))
        assert got == pytest.approx(-lp.fun, abs=1e-8 * max(1.0, abs(lp.fun)))
        assert (r.status is StepStatus.INFEASIBLE) == (got < 0.0)
    assert seen >= 5  # this layout really exercises the fallback
