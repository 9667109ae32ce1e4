"""Planar model: golden values, analytic solutions RK4 must reproduce, its order of accuracy."""

import math

import numpy as np
import pytest

from companion.model import ModelParams, f, f_tuple, jacobian, rk4_step, rk4_step_tuple, tilt_partials

P = ModelParams()


def test_golden_accelerations():
    # hover: upright with F = m g -> no acceleration
    xd = f(np.array([0, 0, 0, 0, 0, 0.0]), np.array([P.mass_kg * P.gravity_m_s2, 0.0]), P)
    assert np.allclose(xd, 0.0, atol=1e-15)
    # tilted to +x by 90 deg: thrust accelerates toward +x, gravity alone acts on y
    xd = f(np.array([0, 0, math.pi / 2, 1.0, 2.0, 3.0]), np.array([10.0, 0.0]), P)
    assert xd == pytest.approx([1.0, 2.0, 3.0, 10.0 / P.mass_kg, -P.gravity_m_s2, 0.0], abs=1e-12)
    # J θ̈ = −M: a positive moment decreases θ
    xd = f(np.zeros(6), np.array([0.0, 2.0]), P)
    assert xd[5] == pytest.approx(-2.0 / P.inertia_kg_m2)


def test_array_and_tuple_flavours_agree_and_shapes_are_checked():
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=6)
        u = rng.uniform([0, -20], [40, 20])
        assert np.allclose(f(x, u, P), f_tuple(tuple(x), u[0], u[1], P), rtol=0, atol=0)
        assert np.allclose(rk4_step(x, u, 0.01, P), rk4_step_tuple(tuple(x), u[0], u[1], 0.01, P), atol=0)
    with pytest.raises(ValueError):
        f(np.zeros(5), np.zeros(2), P)
    with pytest.raises(ValueError):
        rk4_step(np.zeros(6), np.zeros(3), 0.01, P)


def test_free_fall_is_exact():
    x = (1.0, 5.0, 0.3, 0.5, 1.0, 0.0)
    t = 0.0
    for _ in range(100):
        x = rk4_step_tuple(x, 0.0, 0.0, 0.01, P)
        t += 0.01
    g = P.gravity_m_s2
    assert x[0] == pytest.approx(1.0 + 0.5 * t, abs=1e-12)
    assert x[1] == pytest.approx(5.0 + 1.0 * t - 0.5 * g * t * t, abs=1e-11)
    assert x[4] == pytest.approx(1.0 - g * t, abs=1e-11)


def test_constant_moment_spin_up_is_exact():
    m_nm = 1.5
    x = (0.0, 0.0, 0.2, 0.0, 0.0, 0.1)
    for _ in range(50):
        x = rk4_step_tuple(x, P.mass_kg * P.gravity_m_s2 * 0.0, m_nm, 0.02, P)
    t = 1.0
    acc = -m_nm / P.inertia_kg_m2
    assert x[2] == pytest.approx(0.2 + 0.1 * t + 0.5 * acc * t * t, abs=1e-11)
    assert x[5] == pytest.approx(0.1 + acc * t, abs=1e-11)


def test_rk4_is_fourth_order_on_a_rotating_thrust():
    # θ̇ ≠ 0 makes the translational motion non-polynomial: errors must shrink ~16x per halving of dt
    x0 = (0.0, 0.0, 0.0, 0.0, 0.0, 2.0)

    def run(n):
        x = x0
        for _ in range(n):
            x = rk4_step_tuple(x, 12.0, 0.0, 1.0 / n, P)
        return np.array(x)

    # exact: θ = 2t, ẍ = (F/m) sin 2t, ÿ = (F/m) cos 2t − g
    a = 12.0 / P.mass_kg
    t = 1.0
    exact_x = a * (t / 2 - math.sin(2 * t) / 4)
    e1 = abs(run(10)[0] - exact_x)
    e2 = abs(run(20)[0] - exact_x)
    assert e1 > 0
    assert 12.0 < e1 / e2 < 20.0

def test_jacobian_matches_central_differences_of_f():
    # a non-unit mass and inertia, so that a lost or misplaced 1/m or 1/J shows as well as a sign error
    params = ModelParams(mass_kg=1.7, inertia_kg_m2=0.31, gravity_m_s2=9.81)
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(30):
        x = rng.normal(0, 1.5, 6)
        thrust, moment = rng.uniform(1.0, 40.0), rng.uniform(-20.0, 20.0)
        A = jacobian(x, thrust, params)
        A_fd = np.zeros((6, 6))
        for i in range(6):
            e = np.zeros(6)
            e[i] = h
            A_fd[:, i] = (np.array(f_tuple(x + e, thrust, moment, params))
                          - np.array(f_tuple(x - e, thrust, moment, params))) / (2 * h)
        # central differences of sin/cos: error ~h²·F/m ≈ 1e-11, far below the entries (F/m ≈ 0.6 to 24)
        assert np.max(np.abs(A - A_fd)) < 1e-7
        assert np.max(np.abs(A[3:5, 2])) > 0.1  # the state-dependent entries are really exercised
        assert tilt_partials(x[2], thrust, params) == (A[3, 2], A[4, 2])


def test_jacobian_golden_values():
    params = ModelParams(mass_kg=2.0)
    # upright: tilting toward +x (θ up) accelerates toward +x at F/m per rad; ÿ does not change to first order
    A = jacobian(np.zeros(6), 10.0, params)
    assert A[3, 2] == pytest.approx(5.0) and A[4, 2] == pytest.approx(0.0, abs=1e-15)
    # lying on +x (θ = π/2): more tilt points the thrust below the horizon, ÿ falls at F/m per rad
    A = jacobian(np.array([0, 0, math.pi / 2, 0, 0, 0.0]), 10.0, params)
    assert A[3, 2] == pytest.approx(0.0, abs=1e-15) and A[4, 2] == pytest.approx(-5.0)
    # the kinematic rows and nothing else
    expected = np.zeros((6, 6))
    expected[0, 3] = expected[1, 4] = expected[2, 5] = 1.0
    expected[3, 2], expected[4, 2] = A[3, 2], A[4, 2]
    assert np.array_equal(A, expected)
    with pytest.raises(ValueError, match="6 state components"):
        jacobian(np.zeros(5), 1.0, params)


@pytest.mark.parametrize("field", ["mass_kg", "inertia_kg_m2", "max_thrust_n", "max_moment_nm", "gravity_m_s2"])
def test_params_reject_non_positive_and_non_finite(field):
    with pytest.raises(ValueError, match=field):
        ModelParams(**{field: 0.0})
    with pytest.raises(ValueError, match=field):
        ModelParams(**{field: float("nan")})
