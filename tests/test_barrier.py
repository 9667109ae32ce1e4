"""The augmented barrier: σ's derivatives, ĝ against its definition, ĝ̇ and ĥ̇ = A_F F + A_M M + C against
central differences along the true dynamics (a moving, accelerating obstacle with a varying radius, k3 ≠ 0),
and the signs of A_F and A_M where the geometry makes them obvious."""

import math

import numpy as np
import pytest

from companion.config.scenario import BarrierConfig, SigmaConfig
from companion.control.barrier import AugmentedBarrier, ObstacleState, clearance_m, sigma_terms
from companion.model import ModelParams, f_tuple
from moving_disk import MovingDisk  # tests/moving_disk.py (pytest puts tests/ on sys.path)

P = ModelParams()


def _bar(kind="sigma1", k1=0.8, k2=0.7, k3=0.4, beta=1.6, gamma_h=2.0):
    return AugmentedBarrier(BarrierConfig(beta, SigmaConfig(kind, k1, k2, k3)), P, gamma_h)


@pytest.mark.parametrize("kind", ["sigma1", "sigma2"])
def test_sigma_derivatives_match_central_differences(kind):
    rng = np.random.default_rng(3)
    h = 1e-5
    for _ in range(200):
        k1, k2, k3 = rng.uniform(0.1, 2), rng.uniform(0.2, 2), rng.uniform(0, 1.5)
        s = rng.uniform(-5, 5)
        sig, d1, d2 = sigma_terms(kind, k1, k2, k3, s)
        fd1 = (sigma_terms(kind, k1, k2, k3, s + h)[0] - sigma_terms(kind, k1, k2, k3, s - h)[0]) / (2 * h)
        fd2 = (sigma_terms(kind, k1, k2, k3, s + h)[1] - sigma_terms(kind, k1, k2, k3, s - h)[1]) / (2 * h)
        assert d1 == pytest.approx(fd1, rel=1e-6, abs=1e-9)
        assert d2 == pytest.approx(fd2, rel=1e-5, abs=1e-8)
        # Lemma 2's shape: strictly decreasing, bounded by k1, non-negative for s <= 0 when k3 >= 0
        assert d1 < 0
        assert abs(sig) < k1
        if s <= 0:
            assert sig >= 0


def test_sigma1_is_the_papers_formula():
    k1, k2, k3, s = 0.9, 0.8, 0.3, 1.7
    z = -k2 * s + k3
    assert sigma_terms("sigma1", k1, k2, k3, s)[0] == pytest.approx(k1 * (math.exp(z) - 1) / (math.exp(z) + 1), rel=1e-14)
    # sigma2 = −a1 atan(a2 s + a3) with a1 = 2 k1/π, a2 = k2, a3 = −k3
    assert sigma_terms("sigma2", k1, k2, k3, s)[0] == pytest.approx(-(2 * k1 / math.pi) * math.atan(k2 * s - k3), rel=1e-14)
    assert sigma_terms("none", k1, k2, k3, s) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="unknown"):
        sigma_terms("sigma3", k1, k2, k3, s)


def _random_state(rng):
    return (rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3),
            rng.uniform(-3, 3), rng.uniform(-4, 4))


def test_g_hat_matches_its_definition():
    rng = np.random.default_rng(4)
    bar = _bar()
    disk = MovingDisk(rng)
    for _ in range(100):
        x = _random_state(rng)
        ob = disk.at(rng.uniform(0, 3))
        r = np.array(x[:2]) - np.array(ob.center_m)
        q = np.array([math.sin(x[2]), math.cos(x[2])])
        expected = r @ r - bar.beta * ob.radius_m**2 - bar.sigma_k1 * math.tanh((bar.sigma_k3 - bar.sigma_k2_per_m * (r @ q)) / 2)
        t = bar.terms(x, ob)
        assert t.g_hat == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert t.h == pytest.approx(bar.gamma_h * t.g_hat + t.g_hat_dot, rel=1e-14, abs=1e-12)
        assert clearance_m(x[0], x[1], ob) == pytest.approx(math.sqrt(r @ r) - ob.radius_m, abs=1e-12)


def _flow(x, xd, h):
    return tuple(xi + h * di for xi, di in zip(x, xd))


@pytest.mark.parametrize("kind", ["sigma1", "sigma2", "none"])
def test_g_hat_dot_and_h_hat_dot_match_central_differences(kind):
    """(q(X + hẊ, t + h) − q(X − hẊ, t − h)) / 2h for q = ĝ and q = ĥ: the time derivative moves t too."""
    rng = np.random.default_rng(5)
    bar = _bar(kind=kind, k3=0.4)
    h = 1e-6
    worst = 0.0
    for _ in range(300):
        disk = MovingDisk(rng)
        x = _random_state(rng)
        t = rng.uniform(0, 3)
        F, M = rng.uniform(0, 40), rng.uniform(-20, 20)
        xd = f_tuple(x, F, M, P)
        now = bar.terms(x, disk.at(t))
        plus = bar.terms(_flow(x, xd, h), disk.at(t + h))
        minus = bar.terms(_flow(x, xd, -h), disk.at(t - h))
        fd_g = (plus.g_hat - minus.g_hat) / (2 * h)
        fd_h = (plus.h - minus.h) / (2 * h)
        an_h = now.a_f * F + now.a_m * M + now.c
        assert now.g_hat_dot == pytest.approx(fd_g, rel=1e-6, abs=1e-6)
        assert an_h == pytest.approx(fd_h, rel=1e-6, abs=1e-6)
        worst = max(worst, abs(an_h - fd_h) / max(1.0, abs(an_h)))
    assert worst < 1e-6


def test_static_obstacle_terms_do_not_depend_on_absent_motion_terms():
    bar = _bar()
    x = (1.0, 2.0, 0.3, 0.5, -0.2, 0.7)
    a = bar.terms(x, ObstacleState("s", (0.0, 0.0), radius_m=0.8))
    b = bar.terms(x, ObstacleState("s", (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.8, 0.0, 0.0))
    assert a == b
    # an obstacle moving toward the vehicle lowers ĝ̇ (closing speed) and ĥ
    c = bar.terms(x, ObstacleState("s", (0.0, 0.0), (0.5, 1.0), (0.0, 0.0), 0.8))
    assert c.g_hat_dot < a.g_hat_dot and c.h < a.h


def test_signs_of_a_f_and_a_m():
    bar = _bar(k3=0.0)
    ob = ObstacleState("o", (0.0, 0.0), radius_m=1.0)
    # above the obstacle, thrust pointing up (away): more thrust raises ĥ̇
    assert bar.terms((0.0, 3.0, 0.0, 0, 0, 0), ob).a_f > 0
    # below it, thrust pointing up (at the obstacle, far enough that 2s dominates σ'): more thrust lowers ĥ̇
    assert bar.terms((0.0, -3.0, 0.0, 0, 0, 0), ob).a_f < 0
    # to its right, upright: +M tilts the thrust toward −x (at the obstacle) -> A_M < 0; to its left A_M > 0
    right = bar.terms((3.0, 0.0, 0.0, 0, 0, 0), ob)
    left = bar.terms((-3.0, 0.0, 0.0, 0, 0, 0), ob)
    assert right.s == pytest.approx(0.0) and right.p > 0
    assert right.a_m < 0 < left.a_m
    # the sign really is the effect on ĥ: hold M > 0 briefly from the right-hand state and ĥ falls faster
    def h_after(m_nm):
        x = (3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        dt = 1e-3
        for _ in range(50):
            x = _flow(x, f_tuple(x, P.mass_kg * P.gravity_m_s2, m_nm, P), dt)
        return bar.terms(x, ob).h
    assert h_after(5.0) < h_after(0.0) < h_after(-5.0)
    # without σ the moment disappears from ĥ̇ (the reason for the augmentation)
    assert _bar(kind="none").terms((3.0, 0.0, 0.4, 0, 0, 0), ob).a_m == 0.0


def test_barrier_rules_are_reported():
    assert _bar(k1=0.8, beta=1.6).problems(radius_m=1.5) == []
    keys = [p[0] for p in _bar(k1=1.0, beta=1.5).problems(radius_m=1.0)]
    assert keys == ["sigma.k1"]  # k1 must be < (β−1) b² = 0.5
    assert [p[0] for p in _bar(k1=0.1, k2=0.0).problems(radius_m=1.0)] == ["sigma.k1*k2_per_m"]
    assert [p[0] for p in _bar(k1=0.1, k3=-0.5).problems(radius_m=1.0)] == ["sigma.k3"]
    assert _bar(kind="none", k1=5.0).problems(radius_m=1.0) == []
