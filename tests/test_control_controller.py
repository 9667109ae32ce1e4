"""SequentialController: named canonical problems, the start check, the baseline, and hypothesis property
tests over random states and obstacles (every CBF row holds, or the step says so and used the fallback;
never NaN; limits always held), for both QP backends."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from companion.config.scenario import BarrierConfig, SigmaConfig
from companion.control.barrier import ObstacleState
from companion.control.controller import SequentialController, StartupError, StepStatus
from companion.model.angles import wrap_angle_rad
from companion.control.qp import OrientationProblem, QPLimits, solve_without_cbf
from companion.control.reference import RefSample
from companion.control.settings import ControllerConfig, PositionGains

CFG = ControllerConfig()
MODEL = CFG.model
BAR = BarrierConfig(1.5, SigmaConfig("sigma1", 0.4, 1.0, 0.0))
ROCK = ObstacleState("rock", (0.0, 0.0), radius_m=1.0)
BACKENDS = ["daqp", "osqp"]

# Named canonical problems, reused below: (state, reference, obstacles)
HOVER_FAR = ((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), RefSample((0.0, 0.0), (0.0, 0.0), (0.0, 0.0)),
             [ObstacleState("far", (10.0, 10.0), radius_m=1.0)])
# just above the disk, sinking toward it, goal behind it: the CBF row must bind
BOUNDARY_APPROACH = ((0.0, 1.6, 0.0, 0.0, -0.5, 0.0), RefSample((0.0, -3.0), (0.0, 0.0), (0.0, 0.0)), [ROCK])
# falling at 3 m/s onto the disk from 0.8 m: ĥ < 0 and not even F_max restores the row in one step
AGAINST_THRUST_LIMIT = ((0.0, 1.8, 0.0, 0.0, -3.0, 0.0), RefSample((0.0, -3.0), (0.0, 0.0), (0.0, 0.0)), [ROCK])


def _ctrl(cbf=True, backend="daqp", n=1, barrier=BAR):
    return SequentialController(MODEL, CFG, [barrier] * n, cbf, backend=backend)


def _rows(ctrl, x, obstacles):
    return [(t.a_f, t.a_m, ctrl.cbf_rhs(t.h, t.c)) for t in ctrl.barrier_terms(x, obstacles)]


@pytest.mark.parametrize("backend", BACKENDS)
def test_hover_far_from_the_obstacle_is_plain_hover(backend):
    x, ref, obs = HOVER_FAR
    r = _ctrl(backend=backend).step(0.0, x, ref, obs)
    assert r.status is StepStatus.SOLVED and not r.fallback
    assert r.thrust_n == pytest.approx(MODEL.mass_kg * MODEL.gravity_m_s2, abs=1e-7)
    assert r.moment_nm == pytest.approx(0.0, abs=1e-7)
    assert r.min_cbf_margin > 1.0 and r.max_cbf_residual == 0.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_at_the_boundary_the_cbf_row_binds_and_holds(backend):
    x, ref, obs = BOUNDARY_APPROACH
    ctrl = _ctrl(backend=backend)
    r = ctrl.step(0.0, x, ref, obs)
    base = _ctrl(cbf=False, backend=backend).step(0.0, x, ref, obs)
    (af, am, rhs), = _rows(ctrl, x, obs)
    assert r.status is StepStatus.SOLVED and not r.fallback
    assert af * base.thrust_n + am * base.moment_nm < rhs - 1.0  # the nominal input would violate it
    assert af * r.thrust_n + am * r.moment_nm - rhs == pytest.approx(0.0, abs=1e-7)  # active
    assert r.max_cbf_residual <= 1e-9
    assert r.h[0] > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_barrier_against_the_thrust_limit_is_infeasible_and_uses_the_safety_first_fallback(backend):
    x, ref, obs = AGAINST_THRUST_LIMIT
    ctrl = _ctrl(backend=backend)
    r = ctrl.step(0.0, x, ref, obs)
    assert r.status is StepStatus.INFEASIBLE and r.fallback
    assert ctrl.counts["infeasible"] == 1 and ctrl.counts["fallback"] == 1
    assert 0.0 <= r.thrust_n <= MODEL.max_thrust_n and abs(r.moment_nm) <= MODEL.max_moment_nm
    # the fallback maximises the (normalised) CBF margin: here full thrust, and it is not the nominal input
    (af, am, rhs), = _rows(ctrl, x, obs)
    n = math.hypot(af, am)
    lp = linprog([-af / n, -am / n], bounds=[(0, MODEL.max_thrust_n), (-MODEL.max_moment_nm, MODEL.max_moment_nm)])
    assert (af * r.thrust_n + am * r.moment_nm) / n == pytest.approx(-lp.fun, abs=1e-9)
    base = _ctrl(cbf=False, backend=backend).step(0.0, x, ref, obs)
    assert (r.thrust_n, r.moment_nm) != pytest.approx((base.thrust_n, base.moment_nm))
    assert r.max_cbf_residual == pytest.approx(rhs - (af * r.thrust_n + am * r.moment_nm))


def test_baseline_has_no_rows_and_equals_the_closed_form():
    x, ref, obs = BOUNDARY_APPROACH
    r = _ctrl(cbf=False).step(0.0, x, ref, obs)
    assert r.status is StepStatus.SOLVED and r.max_cbf_residual == 0.0 and r.min_cbf_margin == math.inf
    assert len(r.h) == 1  # ĥ is still reported
    og = CFG.orientation
    e = wrap_angle_rad(x[2] - r.theta_c_rad)
    ed = x[5] - r.theta_rate_c_rad_s
    J = MODEL.inertia_kg_m2
    v = 0.5 * J * ed * ed + 0.5 * og.k2 * e * e + og.eps2 * e * ed
    p = OrientationProblem(r.thrust_cmd_n, -(ed + og.eps2 * e / J), -(og.k2 * e * ed + og.eps2 * ed * ed + og.eta2 * v), ())
    cf = solve_without_cbf(p, QPLimits(og.lambda1, og.lambda2, MODEL.max_thrust_n, MODEL.max_moment_nm))
    assert (r.thrust_n, r.moment_nm) == pytest.approx((cf.thrust_n, cf.moment_nm), abs=1e-8)


def test_start_check_names_the_obstacle():
    ctrl = _ctrl(n=2)
    ok = ObstacleState("far", (10.0, 0.0), radius_m=1.0)
    # inside the β-inflated disk with the thrust axis pointing at the centre (σ ≥ 0): ĝ < 0
    with pytest.raises(StartupError, match=r"'rock'.*g_hat"):
        ctrl.check_start(0.0, (0.0, 1.1, math.pi, 0, 0, 0), [ok, ROCK])
    # outside, but rushing toward it: ĥ ≤ 0
    with pytest.raises(StartupError, match=r"'rock'.*h_hat"):
        ctrl.check_start(0.0, (0.0, 2.0, 0.0, 0.0, -5.0, 0.0), [ok, ROCK])
    ctrl.check_start(0.0, (0.0, 3.0, 0.0, 0.0, 0.0, 0.0), [ok, ROCK])  # fine
    # σ's rule k1 < (β − 1) b² is checked against the obstacle's radius
    big_k1 = BarrierConfig(1.5, SigmaConfig("sigma1", 0.6, 1.0, 0.0))
    with pytest.raises(StartupError, match=r"'rock'.*sigma.k1"):
        _ctrl(barrier=big_k1).check_start(0.0, (0.0, 3.0, 0.0, 0, 0, 0), [ROCK])
    assert issubclass(StartupError, ValueError)


def test_bad_inputs_raise_instead_of_flying():
    ctrl = _ctrl()
    x, ref, obs = HOVER_FAR
    with pytest.raises(ValueError, match="theta_rad"):
        ctrl.step(0.0, (0.0, 0.0, float("nan"), 0, 0, 0), ref, obs)
    with pytest.raises(ValueError, match="6 entries"):
        ctrl.step(0.0, (0.0, 0.0), ref, obs)
    with pytest.raises(ValueError, match="obstacle states"):
        ctrl.step(0.0, x, ref, obs * 2)
    with pytest.raises(ValueError, match="t_s"):
        ctrl.step(float("nan"), x, ref, obs)
    with pytest.raises(ValueError, match="'far'.*non-finite"):
        ctrl.step(0.0, x, ref, [ObstacleState("far", (10.0, float("nan")), radius_m=1.0)])
    with pytest.raises(ValueError, match="'far'.*non-finite"):
        ctrl.step(0.0, x, ref, [ObstacleState("far", (10.0, 10.0), (float("inf"), 0.0), radius_m=1.0)])
    with pytest.raises(ValueError, match="reference"):
        ctrl.step(0.0, x, RefSample((float("nan"), 0.0), (0.0, 0.0), (0.0, 0.0)), obs)
    assert ctrl.counts["steps"] == 0  # nothing was counted as a step


def test_invalid_gains_are_refused_in_code_too():
    bad = ControllerConfig(position=PositionGains(k1=1.0, eps1=2.0))  # ε1² ≥ m k1
    with pytest.raises(ValueError, match="eps1"):
        SequentialController(MODEL, bad, [BAR])


def test_theta_rate_estimate_follows_a_turning_command_and_resets():
    """θ_c turns at a constant rate when the goal circles the vehicle; the filtered estimate converges to it."""
    ctrl = _ctrl(n=0)
    dt = 0.004
    omega = 0.5
    est = []
    for k in range(200):
        t = k * dt
        ang = omega * t
        goal = (0.5 * math.sin(ang), 0.5 * math.cos(ang))
        r = ctrl.step(t, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), RefSample(goal, (0.0, 0.0), (0.0, 0.0)), [])
        est.append((r.theta_c_rad, r.theta_rate_c_rad_s))
    thetas = np.unwrap([e[0] for e in est])
    true_rate = (thetas[-1] - thetas[-2]) / dt
    assert true_rate > 0.05
    assert est[-1][1] == pytest.approx(true_rate, rel=0.02)
    ctrl.reset()
    assert ctrl.counts["steps"] == 0
    assert ctrl.step(0.0, (0.0,) * 6, RefSample((1.0, 1.0), (0, 0), (0, 0)), []).theta_rate_c_rad_s == 0.0


def test_analytic_theta_rate_mode_uses_the_differentiated_closed_form():
    import dataclasses

    cfg = dataclasses.replace(CFG, orientation=dataclasses.replace(CFG.orientation, theta_rate_c_source="analytic"))
    ctrl = SequentialController(MODEL, cfg, [], True)
    x = (0.2, -0.1, 0.05, 0.3, -0.2, 0.0)
    ref = RefSample((1.0, 0.5), (0.5, 0.0), (0.0, -0.5), (0.1, 0.0))
    first = ctrl.step(0.0, x, ref, [])
    # the first step assumes no thrust is applied yet (free fall); then the thrust just returned
    from companion.control.position import solve_position_qp

    def expected(F):
        a = F / MODEL.mass_kg
        return solve_position_qp(x[0], x[1], x[3], x[4], math.sin(x[2]), math.cos(x[2]), ref, cfg.position, MODEL,
                                 (a * math.sin(x[2]), a * math.cos(x[2]) - MODEL.gravity_m_s2)).theta_c_rate_rad_s
    assert first.theta_rate_c_rad_s == pytest.approx(expected(0.0), rel=1e-12)
    second = ctrl.step(0.004, x, ref, [])
    assert second.theta_rate_c_rad_s == pytest.approx(expected(first.thrust_n), rel=1e-12)
    assert second.theta_rate_c_rad_s != pytest.approx(first.theta_rate_c_rad_s)


# --- property tests -------------------------------------------------------------------------------
coord = st.floats(-6, 6)
vel = st.floats(-5, 5)


@st.composite
def obstacle_cases(draw):
    k = draw(st.integers(1, 3))
    obs, bars = [], []
    for j in range(k):
        r = draw(st.floats(0.3, 1.5))
        beta = draw(st.floats(1.2, 2.0))
        k1 = draw(st.floats(0.1, 0.95)) * (beta - 1) * r * r
        bars.append(BarrierConfig(beta, SigmaConfig(draw(st.sampled_from(["sigma1", "sigma2"])), k1,
                                                    draw(st.floats(0.3, 1.5)), draw(st.floats(0.0, 1.0)))))
        obs.append(ObstacleState(f"o{j}", (draw(coord), draw(coord)), (draw(st.floats(-2, 2)), draw(st.floats(-2, 2))),
                                 (draw(st.floats(-2, 2)), draw(st.floats(-2, 2))), r))
    x = (draw(coord), draw(coord), draw(st.floats(-math.pi, math.pi)), draw(vel), draw(vel), draw(st.floats(-6, 6)))
    ref = RefSample((draw(coord), draw(coord)), (draw(st.floats(-3, 3)), draw(st.floats(-3, 3))),
                    (draw(st.floats(-3, 3)), draw(st.floats(-3, 3))))
    return x, ref, obs, bars


def _lp_best_worst_margin(rows):
    A_ub = [[-a / math.hypot(a, b), -b / math.hypot(a, b), 1.0] for a, b, _ in rows]
    b_ub = [-c / math.hypot(a, b) for a, b, c in rows]
    lp = linprog([0, 0, -1], A_ub=A_ub, b_ub=b_ub, method="highs",
                 bounds=[(0, MODEL.max_thrust_n), (-MODEL.max_moment_nm, MODEL.max_moment_nm), (None, None)])
    return -lp.fun


@pytest.mark.parametrize("backend", BACKENDS)
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=obstacle_cases())
def test_property_rows_hold_or_the_step_says_infeasible(backend, case):
    x, ref, obs, bars = case
    ctrl = SequentialController(MODEL, CFG, bars, True, backend=backend)
    # two steps: the second one exercises the θ̇_c estimate and the solver's warm start
    for t in (0.0, 0.004):
        r = ctrl.step(t, x, ref, obs)
        assert math.isfinite(r.thrust_n) and math.isfinite(r.moment_nm)
        assert 0.0 <= r.thrust_n <= MODEL.max_thrust_n
        assert -MODEL.max_moment_nm <= r.moment_nm <= MODEL.max_moment_nm
        rows = _rows(ctrl, x, obs)
        worst = min(a * r.thrust_n + b * r.moment_nm - c for a, b, c in rows)
        assert r.max_cbf_residual == pytest.approx(max(0.0, -worst), abs=1e-12)
        if not r.fallback:
            assert r.status is StepStatus.SOLVED
            assert worst >= -1e-9
        else:
            assert r.status in (StepStatus.INFEASIBLE, StepStatus.UNVERIFIED)
            best = _lp_best_worst_margin(rows)
            if r.status is StepStatus.INFEASIBLE:
                assert best < 1e-9  # an LP solver agrees: no input in the box meets every row
            normalised = min((a * r.thrust_n + b * r.moment_nm - c) / math.hypot(a, b) for a, b, c in rows)
            assert normalised == pytest.approx(best, abs=1e-7)  # the fallback really maximises the worst margin


@settings(max_examples=100, deadline=None)
@given(case=obstacle_cases())
def test_property_baseline_is_always_solved_within_limits(case):
    x, ref, obs, bars = case
    r = SequentialController(MODEL, CFG, bars, False).step(0.0, x, ref, obs)
    assert r.status is StepStatus.SOLVED and not r.fallback
    assert 0.0 <= r.thrust_n <= MODEL.max_thrust_n and abs(r.moment_nm) <= MODEL.max_moment_nm
