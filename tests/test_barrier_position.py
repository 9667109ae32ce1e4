"""The position level's barrier (math.md, "The position level's barrier"): the row of the plain barrier's
second-order CBF against central differences along the double integrator (moving, accelerating obstacle with a
varying radius) and a golden value; the exact projection onto the rows against brute force; the filter's
result; the controller's gate (only where ĥ decays under zero input and the commanded thrust has no component
away from the obstacle), and that with the filter off, or where the gate is shut, the step is the paper's."""

import dataclasses
import math
import pathlib

import numpy as np
import pytest

from companion.config.controller import load_controller_config
from companion.config.scenario import BarrierConfig, SigmaConfig, load_scenario
from companion.control.barrier import ObstacleState, position_barrier_row
from companion.control.controller import SequentialController
from companion.control.position import (
    filter_position_force,
    project_onto_rows,
    solve_position_qp,
    thrust_command,
)
from companion.control.reference import RefSample
from companion.lab.simulate import run_scenario
from moving_disk import MovingDisk  # tests/moving_disk.py (pytest puts tests/ on sys.path)

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = load_controller_config()
M = CFG.model


def _h_p(p, v, ob, beta, gamma):
    r = np.asarray(p) - np.asarray(ob.center_m)
    rd = np.asarray(v) - np.asarray(ob.velocity_m_s)
    g = r @ r - beta * ob.radius_m ** 2
    gd = 2 * r @ rd - 2 * beta * ob.radius_m * ob.radius_rate_m_s
    return gamma * g + gd


def test_row_matches_central_differences_of_h_along_the_motion():
    """ḣ_p = n·f + (input-free part) against (h_p(t + h) − h_p(t − h)) / 2h with m p̈ = f (f random), the obstacle
    moving and accelerating and its radius varying; and rhs = −(input-free part) − γ h_p (the row ḣ_p ≥ −γ h_p)."""
    rng = np.random.default_rng(11)
    h = 1e-5
    for _ in range(300):
        mass = rng.uniform(0.5, 3.0)
        beta = rng.uniform(1.1, 2.5)
        gamma = rng.uniform(0.5, 4.0)
        disk = MovingDisk(rng)
        p0 = rng.uniform(-4, 4, size=2)
        v0 = rng.uniform(-3, 3, size=2)
        f = rng.uniform(-20, 20, size=2)
        acc = f / mass
        t0 = rng.uniform(0, 2)
        row = position_barrier_row(p0[0], p0[1], v0[0], v0[1], disk.at(t0), beta, gamma, mass)

        def h_at(dt):
            return _h_p(p0 + v0 * dt + 0.5 * acc * dt * dt, v0 + acc * dt, disk.at(t0 + dt), beta, gamma)

        fd = (h_at(h) - h_at(-h)) / (2 * h)
        analytic = row.n_x * f[0] + row.n_y * f[1] + row.h_dot_free
        assert analytic == pytest.approx(fd, rel=1e-6, abs=1e-6)
        assert row.h == pytest.approx(h_at(0.0), rel=1e-12, abs=1e-12)
        assert row.rhs == pytest.approx(-row.h_dot_free - gamma * row.h, rel=1e-12, abs=1e-12)


def test_row_golden_value_vehicle_at_rest_above_a_disk():
    # 3 m above a unit disk, at rest, beta = 1.5, gamma = 2, m = 1: g = 9 - 1.5 = 7.5, g_dot = 0, h = 15, and the
    # input-free part is 0, so the row is (0, 6)·f >= -30: f_y >= -5 N (free fall, f_y = -9.81 N, breaks it)
    row = position_barrier_row(0.0, 3.0, 0.0, 0.0, ObstacleState("d", (0.0, 0.0), radius_m=1.0), 1.5, 2.0, 1.0)
    assert (row.n_x, row.n_y, row.h, row.h_dot_free) == pytest.approx((0.0, 6.0, 15.0, 0.0))
    assert row.rhs == pytest.approx(-30.0)
    # approaching it at 1 m/s: g_dot = 2 r·v = -6, h = 15 - 6 = 9, free = gamma g_dot + 2|v|^2 = -12 + 2 = -10
    row = position_barrier_row(0.0, 3.0, 0.0, -1.0, ObstacleState("d", (0.0, 0.0), radius_m=1.0), 1.5, 2.0, 1.0)
    assert (row.h, row.h_dot_free, row.rhs) == pytest.approx((9.0, -10.0, 10.0 - 18.0))


def _cost(f, f0, q):
    return q[0] * (f[0] - f0[0]) ** 2 + q[1] * (f[1] - f0[1]) ** 2


def test_projection_is_the_exact_optimum():
    """Against a brute-force search: the result meets every row and no feasible sample is closer (Q metric)."""
    rng = np.random.default_rng(5)
    solved = 0
    for _ in range(300):
        k = int(rng.integers(1, 5))
        q = tuple(rng.uniform(0.3, 3.0, size=2))
        f0 = tuple(rng.uniform(-10, 10, size=2))
        rows = [(*rng.normal(size=2), rng.uniform(-10, 10)) for _ in range(k)]
        f = project_onto_rows(f0, rows, q)
        samples = rng.uniform(-40, 40, size=(4000, 2))
        ok = np.all(np.stack([samples @ np.array(r[:2]) - r[2] for r in rows], axis=1) >= 0, axis=1)
        if f is None:
            assert not ok.any()  # none of the samples meets every row either
            continue
        solved += 1
        for nx, ny, b in rows:
            assert nx * f[0] + ny * f[1] >= b - 1e-7 * (1 + abs(b))
        if ok.any():
            best = min(_cost(s, f0, q) for s in samples[ok])
            assert _cost(f, f0, q) <= best + 1e-9
    assert solved > 100


def test_projection_golden_values():
    # f0 meets the row: returned as is (the same tuple)
    f0 = (1.0, 2.0)
    assert project_onto_rows(f0, [(0.0, 1.0, 0.0)], (1.0, 1.0)) is f0
    # one row f_y >= 3 from (1, 2): (1, 3); with Q the projection onto a row along y does not move x
    assert project_onto_rows((1.0, 2.0), [(0.0, 1.0, 3.0)], (5.0, 0.5)) == pytest.approx((1.0, 3.0))
    # f_x + f_y >= 2 from the origin, Q = I: (1, 1); Q = diag(1, 3): x moves three times as far as y
    assert project_onto_rows((0.0, 0.0), [(1.0, 1.0, 2.0)], (1.0, 1.0)) == pytest.approx((1.0, 1.0))
    assert project_onto_rows((0.0, 0.0), [(1.0, 1.0, 2.0)], (1.0, 3.0)) == pytest.approx((1.5, 0.5))
    # two rows active: the corner (f_x >= 1, f_y >= 1) from (0, 0)
    assert project_onto_rows((0.0, 0.0), [(1.0, 0.0, 1.0), (0.0, 1.0, 1.0)], (1.0, 1.0)) == pytest.approx((1.0, 1.0))
    # contradictory rows (f_x >= 1 and -f_x >= 0): none
    assert project_onto_rows((0.0, 0.0), [(1.0, 0.0, 1.0), (-1.0, 0.0, 0.0)], (1.0, 1.0)) is None


def test_filter_recomputes_the_command_from_the_filtered_force():
    ref = RefSample((0.0, -5.0), (0.0, 0.0), (0.0, 0.0))
    st, ct = math.sin(0.3), math.cos(0.3)
    pos = solve_position_qp(0.0, 0.0, 0.0, 0.0, st, ct, ref, CFG.position, M)
    assert filter_position_force(pos, [], st, ct, CFG.position, M) is pos
    assert filter_position_force(pos, [(0.0, 1.0, pos.force_n[1] - 1.0)], st, ct, CFG.position, M) is pos  # met
    out = filter_position_force(pos, [(0.0, 1.0, -2.0)], st, ct, CFG.position, M)  # asks f_y >= -2 N
    assert out.barrier_filtered and out.force_n == pytest.approx((pos.force_n[0], -2.0))
    t_vec, f_c, theta_c, clipped = thrust_command(out.force_n[0], out.force_n[1], st, ct, CFG.position, M)
    assert (out.thrust_vec_n, out.thrust_cmd_n, out.theta_c_rad, out.tilt_clipped) == (t_vec, f_c, theta_c, clipped)
    assert out.theta_c_rad == pytest.approx(math.atan2(out.force_n[0], out.force_n[1] + M.mass_kg * M.gravity_m_s2))
    # thrust_command is the position level's own tail: the same numbers for the unfiltered force
    assert thrust_command(pos.force_n[0], pos.force_n[1], st, ct, CFG.position, M) == (
        pos.thrust_vec_n, pos.thrust_cmd_n, pos.theta_c_rad, pos.tilt_clipped)


def _ctrl(enabled=True):
    cfg = dataclasses.replace(CFG, cbf=dataclasses.replace(CFG.cbf, position_barrier=enabled))
    return SequentialController(M, cfg, [BarrierConfig(1.5, SigmaConfig("sigma1", 0.4, 1.0, 0.0))])


def _compare(state, goal, disk):
    ref = RefSample(goal, (0.0, 0.0), (0.0, 0.0))
    on, off = _ctrl(True), _ctrl(False)
    a = on.step(0.0, state, ref, [disk])
    b = off.step(0.0, state, ref, [disk])
    return on, a, b


def test_gate_opens_above_an_obstacle_when_the_dive_points_at_it():
    """Diving left and down at 3 m/s towards a disk below-left, goal far beyond it: C < 0 (gravity and the approach
    make ĥ decay under zero input) and the commanded thrust leans towards the disk's side (r·T* <= 0): the force is
    filtered, the commanded thrust axis turns away from the disk (r·T grows), and the row holds for it."""
    disk = ObstacleState("d", (-3.0, -2.6), radius_m=0.8)
    state = (0.0, 0.0, -0.9, -2.2, -2.0, 0.0)
    on, a, b = _compare(state, (-6.0, -5.0), disk)
    assert on.counts["position_barrier"] == 1
    terms = on.barrier_terms(state, [disk])[0]
    assert terms.c < 0.0 and terms.h > 0.0  # ĥ still positive but decaying under zero input
    r = (state[0] - disk.center_m[0], state[1] - disk.center_m[1])

    def along(theta):  # r·q(θ): how far the thrust axis θ points away from the disk
        return r[0] * math.sin(theta) + r[1] * math.cos(theta)

    assert along(a.theta_c_rad) > along(b.theta_c_rad)
    # the CLF's force breaks the position row; the filtered one meets it and gives the θ_c the step used
    ref = RefSample((-6.0, -5.0), (0.0, 0.0), (0.0, 0.0))
    st, ct = math.sin(-0.9), math.cos(-0.9)
    pos = solve_position_qp(0.0, 0.0, -2.2, -2.0, st, ct, ref, CFG.position, M)
    row = position_barrier_row(0.0, 0.0, -2.2, -2.0, disk, 1.5, CFG.cbf.gamma_h, M.mass_kg)
    assert row.n_x * pos.force_n[0] + row.n_y * pos.force_n[1] < row.rhs
    assert r[0] * pos.force_n[0] + r[1] * (pos.force_n[1] + M.mass_kg * M.gravity_m_s2) <= 0.0  # leans at it
    out = filter_position_force(pos, [(row.n_x, row.n_y, row.rhs)], st, ct, CFG.position, M)
    assert row.n_x * out.force_n[0] + row.n_y * out.force_n[1] >= row.rhs - 1e-9 * (1 + abs(row.rhs))
    assert out.theta_c_rad == a.theta_c_rad and out.thrust_cmd_n == a.thrust_cmd_n


@pytest.mark.parametrize("state, goal, disk", [
    # below the disk, climbing at it: C > 0 (cutting the thrust lets it fall away): shut
    ((0.0, 0.0, 0.0, 0.0, 2.0, 0.0), (0.0, 6.0), ObstacleState("d", (0.3, 3.0), radius_m=1.0)),
    # above the disk, descending, thrust commanded up (away from it): r·T* > 0: shut
    ((0.0, 3.0, 0.0, 0.0, -1.0, 0.0), (0.0, 2.5), ObstacleState("d", (0.0, 0.0), radius_m=0.8)),
])
def test_gate_shut_gives_the_papers_step_bit_for_bit(state, goal, disk):
    on, a, b = _compare(state, goal, disk)
    assert on.counts["position_barrier"] == 0
    assert a == b


def test_disabled_filter_never_acts():
    disk = ObstacleState("d", (-2.5, -2.0), radius_m=0.8)
    off = _ctrl(False)
    off.step(0.0, (0.0, 0.0, -0.9, -2.2, -2.0, 0.0), RefSample((-6.0, -5.0), (0.0, 0.0), (0.0, 0.0)), [disk])
    assert off.counts["position_barrier"] == 0
    assert CFG.cbf.position_barrier is True  # the shipped config has it on


@pytest.mark.timeout(600)
def test_scenario_a_never_opens_the_gate():
    """Scenario (a): the vehicle passes below and beside its disk, so ĥ never decays under zero input while the
    thrust asked for leans at the disk: the filter never acts and (a) flies as the paper's position level."""
    s = run_scenario(load_scenario(ROOT / "config" / "scenarios" / "a.yaml"), CFG).summary
    assert s["position_barrier_steps"] == 0 and s["infeasible_steps"] == 0


def test_vectorised_path_filters_as_the_scalar_one():
    """The gate reads C_j from the numpy bank on the vectorised path: the same step, to the last bit."""
    disk = ObstacleState("d", (-3.0, -2.6), radius_m=0.8)
    far = ObstacleState("e", (8.0, 8.0), radius_m=0.5)
    bars = [BarrierConfig(1.5, SigmaConfig("sigma1", 0.4, 1.0, 0.0)), BarrierConfig(1.5, SigmaConfig("sigma1", 0.1, 1.0, 0.0))]
    state = (0.0, 0.0, -0.9, -2.2, -2.0, 0.0)
    ref = RefSample((-6.0, -5.0), (0.0, 0.0), (0.0, 0.0))
    scalar = SequentialController(M, CFG, bars, vectorize_from_k=100)
    vector = SequentialController(M, CFG, bars, vectorize_from_k=1)
    a = scalar.step(0.0, state, ref, [disk, far])
    b = vector.step(0.0, state, ref, [disk, far])
    assert scalar.counts["position_barrier"] == vector.counts["position_barrier"] == 1
    assert (a.theta_c_rad, a.thrust_cmd_n, a.thrust_n, a.moment_nm) == (b.theta_c_rad, b.thrust_cmd_n, b.thrust_n, b.moment_nm)
