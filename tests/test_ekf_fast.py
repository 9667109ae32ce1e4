"""The EKF's precomputed updates (prepare() → a few mat-vec products) against filterpy's own update().

filterpy's ExtendedKalmanFilter is the reference: after every update on the fast path the filter must
hold exactly (to ~1e-12) what filterpy's update() gives from the same prior, with the same gating
decisions and counters, over long randomised sequences that include gated outliers, duplicates,
out-of-order samples, gaps, missing messages, changed inputs, held mode and re-initialisation.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from companion.estimation import ekf as ekf_mod
from companion.estimation.ekf import EkfConfig, PlanarEKF, UpdateResult
from companion.model.angles import wrap_angle_rad
from companion.model.dynamics import f as model_f
from companion.model.params import ModelParams

M_KG, J_KG_M2, G = 1.0, 0.25, 9.81
SIG = np.array([0.01, 0.01, 0.005, 0.02, 0.02, 0.02])  # x, y, θ, ẋ, ẏ, θ̇ (the bundled vehicle's noise)
PERIOD_MS = 4


def _cfg(**kw) -> EkfConfig:
    return EkfConfig(mass_kg=M_KG, inertia_kg_m2=J_KG_M2, gravity_m_s2=G, max_predict_step_s=0.004, **kw)


def _close(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> float:
    """max |a − b| relative to max(1, max |b|); asserts it is below ``tol``."""
    d = float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) / max(1.0, float(np.max(np.abs(b))))
    assert d <= tol, d
    return d


def _truth_step(X: np.ndarray, F: float, M: float, dt: float) -> np.ndarray:
    params = ModelParams(mass_kg=M_KG, inertia_kg_m2=J_KG_M2, gravity_m_s2=G)
    f = lambda s: model_f(s, np.array([F, M]), params)  # noqa: E731  (the model's Ẋ, the one the EKF predicts with)
    k1 = f(X)
    k2 = f(X + 0.5 * dt * k1)
    k3 = f(X + 0.5 * dt * k2)
    k4 = f(X + dt * k3)
    return X + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


class Pair:
    """The fast filter and the filterpy-path reference, fed the same calls; compared after each."""

    def __init__(self) -> None:
        self.fast = PlanarEKF(_cfg(), fast_updates=True)
        self.ref = PlanarEKF(_cfg(), fast_updates=False)
        self.max_dx = self.max_dP = 0.0
        self.results: list[UpdateResult] = []

    def both(self, name: str, *args):
        ra = getattr(self.fast, name)(*args)
        rb = getattr(self.ref, name)(*args)
        assert ra == rb, (name, args, ra, rb)
        if isinstance(ra, UpdateResult):
            self.results.append(ra)
        self.compare(accepted=ra is UpdateResult.ACCEPTED)
        return ra

    def compare(self, accepted: bool = False) -> None:
        a, b = self.fast, self.ref
        assert a.t_s == b.t_s
        assert a.counters.as_dict() == b.counters.as_dict()
        if not a.initialised:
            return
        self.max_dx = max(self.max_dx, _close(a.kf.x, b.kf.x))
        self.max_dP = max(self.max_dP, _close(a.kf.P, b.kf.P))
        assert a.healthy(0.5, 0.3) == b.healthy(0.5, 0.3)
        if accepted:  # what filterpy's update leaves besides x and P
            for attr in ("K", "S", "SI", "y", "z", "x_post", "P_post"):
                _close(getattr(a.kf, attr), getattr(b.kf, attr))
        P = a.kf.P
        if np.all(np.isfinite(P)):
            assert float(np.max(np.abs(P - P.T))) <= 1e-12 * float(np.max(np.abs(P)))
            assert float(np.linalg.eigvalsh(0.5 * (P + P.T)).min()) > 0.0  # Joseph form: P stays SPD


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_path_matches_filterpy_update_over_a_long_randomised_sequence(seed):
    rng = np.random.default_rng(seed)
    pair = Pair()
    X = np.array([0.0, 0.0, 0.1, 0.5, 0.0, 0.0])
    T = 1000  # vehicle time in ms, as time_boot_ms
    pair.both("initialise", T / 1000.0, X + rng.normal(0, SIG))
    F, M = M_KG * G, 0.0
    events: dict[str, int] = {}

    def note(e: str) -> None:
        events[e] = events.get(e, 0) + 1

    held = False
    for _ in range(4000):
        # the vehicle: one period under the input the companion sent
        steps = 1
        if rng.random() < 0.03:
            steps = int(rng.integers(2, 6))  # a gap: some periods without any sample
            note("gap")
        for _ in range(steps):
            if not held:
                for _ in range(4):
                    X = _truth_step(X, F, M, PERIOD_MS / 4000.0)
            T += PERIOD_MS
        t = T / 1000.0
        z = X + rng.normal(0, SIG)
        pos = (t, z[0], z[1], z[3], z[4])
        att = (t, wrap_angle_rad(z[2]), z[5])
        r = rng.random()
        if r < 0.04:
            pos = (t, z[0] + rng.normal(0, 0.3), z[1], z[3], z[4] + rng.normal(0, 1.0))  # outlier: gated (mostly)
            note("pos outlier")
        elif r < 0.08:
            att = (t, wrap_angle_rad(z[2] + rng.normal(0, 0.2)), z[5])
            note("att outlier")
        elif r < 0.09:
            pos = (t, math.nan, z[1], z[3], z[4])
            note("invalid")
        order = [("update_position", pos), ("update_attitude", att)]
        r = rng.random()
        if r < 0.04:
            order = order[::-1]
            note("attitude first")
        elif r < 0.07:
            order = order[1:]
            note("position missing")
        elif r < 0.09:
            order = order[:1]
            note("attitude missing")
        elif r < 0.12:
            order.append(order[0])
            note("duplicate")
        elif r < 0.15:
            old = (t - PERIOD_MS / 1000.0,)
            order.insert(1, (order[0][0], old + order[0][1][1:]))
            note("out of order")
        for name, args in order:
            pair.both(name, *args)
        # the companion: a control step, then the input it applies, then the idle-time preparation
        x = pair.fast.x
        F = float(np.clip(M_KG * (G + 2.0 * (0.0 - x[1]) - 1.5 * x[4]), 0.0, 40.0))
        M = float(np.clip(J_KG_M2 * (8.0 * wrap_angle_rad(x[2] - 0.1 * math.sin(T / 700.0)) + 2.0 * x[5]), -20, 20))
        pair.both("apply_input", t, F, M)
        r = rng.random()
        nxt = (T + PERIOD_MS) / 1000.0
        if r < 0.03:
            pair.both("prepare", nxt + 0.001)  # the wrong time
            note("prepare wrong time")
        elif r < 0.05:
            note("no prepare")
        elif r < 0.07:
            pair.both("prepare", nxt)
            pair.both("apply_input", t, F + 0.5, M)  # an input changed after preparing
            F += 0.5
            note("input changed")
        else:
            pair.both("prepare", nxt)
        r = rng.random()
        if r < 0.004:
            held = not held
            pair.both("set_held", held)
            note("held toggled")
        elif r < 0.006:
            pair.both("initialise", t, X + rng.normal(0, SIG))
            note("re-initialised")
        elif r < 0.007:
            a = np.asarray(pair.fast.kf.P)
            for f in (pair.fast, pair.ref):  # a covariance edited in place (as a test or a tool might)
                f.kf.P[:2, :2] *= 1.0 + 1e-6
            assert a is pair.fast.kf.P
            pair.compare()
            note("P edited in place")
    paths = pair.fast.update_paths
    n_updates = sum(1 for r in pair.results if r in (UpdateResult.ACCEPTED, UpdateResult.GATED))
    assert paths["precomputed"] + paths["filterpy"] == sum(1 for r in pair.results if r is UpdateResult.ACCEPTED)
    assert paths["precomputed"] > 0.7 * n_updates  # the fast path is what flies
    assert paths["filterpy"] > 20  # and the fallback was exercised
    assert pair.ref.update_paths["precomputed"] == 0
    c = pair.fast.counters
    assert c.gated_position > 50 and c.gated_attitude > 50 and c.duplicates > 50 and c.out_of_order > 50
    assert all(events.get(e, 0) > 0 for e in ("gap", "held toggled", "re-initialised", "P edited in place"))
    assert pair.max_dx <= 1e-12 and pair.max_dP <= 1e-12


def _prepared_filter(seed: int = 7) -> tuple[PlanarEKF, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = PlanarEKF(_cfg())
    A = rng.normal(0, 0.03, (6, 6))
    X0 = rng.normal(0, 1, 6)
    f.initialise(1.0, X0, A @ A.T + 1e-4 * np.eye(6))
    f.set_held(False)
    f.apply_input(1.0, 11.0, 0.3)
    f.prepare(1.004)
    return f, X0


def test_one_prepared_update_is_filterpy_update_on_a_copy_of_the_prior():
    f, X0 = _prepared_filter()
    ref = PlanarEKF(_cfg(), fast_updates=False)
    ref.initialise(1.0, X0, f.P)
    ref.set_held(False)
    ref.apply_input(1.0, 11.0, 0.3)
    ref.predict_to(1.004)
    prior = copy.deepcopy(ref.kf)
    z = ref.x[[0, 1, 3, 4]] + np.array([0.01, -0.02, 0.03, 0.0])
    assert f.update_position(1.004, *z) is UpdateResult.ACCEPTED
    assert f.update_paths == {"precomputed": 1, "filterpy": 0}
    # filterpy's own update() from the same prior, called directly
    prior.update(z, ekf_mod._hj_pos, ekf_mod._hx_pos, R=f._R_pos)
    prior.x[2] = wrap_angle_rad(float(prior.x[2]))
    _close(f.kf.x, prior.x, 1e-14)  # x + K y summed in floats: rounding only
    for attr in ("P", "K", "S", "SI", "P_post"):  # the z-independent terms: filterpy's operations, bit for bit
        assert np.array_equal(getattr(f.kf, attr), getattr(prior, attr)), attr
    # then the attitude update after it (position accepted), against filterpy again
    prior2 = copy.deepcopy(f.kf)
    za = np.array([wrap_angle_rad(float(f.x[2]) + 0.004), float(f.x[5]) - 0.01])
    assert f.update_attitude(1.004, *za) is UpdateResult.ACCEPTED
    assert f.update_paths == {"precomputed": 2, "filterpy": 0}
    prior2.update(za, ekf_mod._hj_att, ekf_mod._hx_att, R=f._R_att, residual=ekf_mod._residual_att)
    prior2.x[2] = wrap_angle_rad(float(prior2.x[2]))
    _close(f.kf.x, prior2.x, 1e-14)
    for attr in ("P", "K", "S", "SI", "P_post"):
        assert np.array_equal(getattr(f.kf, attr), getattr(prior2, attr)), attr


def test_attitude_after_a_gated_position_uses_the_prior_gains():
    f, _ = _prepared_filter(8)
    ref = copy.deepcopy(f)
    ref.fast_updates = False
    ref._gains_pos, ref._gains_att = None, ()
    x = f.x
    for g in (f, ref):
        assert g.update_position(1.004, x[0] + 5.0, x[1], x[3], x[4]) is UpdateResult.GATED
        assert g.update_attitude(1.004, x[2] + 0.002, x[5]) is UpdateResult.ACCEPTED
    assert f.update_paths == {"precomputed": 1, "filterpy": 0} and ref.update_paths["precomputed"] == 0
    _close(f.kf.x, ref.kf.x, 1e-14)
    _close(f.kf.P, ref.kf.P, 1e-14)


def test_attitude_wraps_across_pi_on_the_fast_path():
    f, _ = _prepared_filter(9)
    f.initialise(1.0, [0.0, 0.0, math.pi - 0.001, 0.0, 0.0, 0.0], np.diag([1e-4] * 6))
    f.apply_input(1.0, 0.0, 0.0)
    f.prepare(1.004)
    assert f.update_attitude(1.004, -math.pi + 0.001, 0.0) is UpdateResult.ACCEPTED  # 0.002 rad away, not 2π
    assert f.update_paths["precomputed"] == 1
    assert abs(wrap_angle_rad(f.x[2] - math.pi)) < 0.002


def test_a_covariance_edited_after_prepare_takes_filterpy_update():
    f, _ = _prepared_filter(10)
    ref = copy.deepcopy(f)
    ref.fast_updates = False
    ref._gains_pos, ref._gains_att = None, ()
    for g in (f, ref):
        g.predict_to(1.004)
        g.kf.P[:2, :2] *= 4.0  # in place, after the gains were computed
        x = g.x
        assert g.update_position(1.004, x[0] + 0.01, x[1], x[3], x[4]) is UpdateResult.ACCEPTED
    assert f.update_paths == {"precomputed": 0, "filterpy": 1}
    _close(f.kf.x, ref.kf.x, 1e-15)
    _close(f.kf.P, ref.kf.P, 1e-15)


def test_module_default_selects_the_path(monkeypatch):
    monkeypatch.setattr(ekf_mod, "DEFAULT_FAST_UPDATES", False)
    assert PlanarEKF(_cfg()).fast_updates is False
    monkeypatch.setattr(ekf_mod, "DEFAULT_FAST_UPDATES", True)
    assert PlanarEKF(_cfg()).fast_updates is True
    assert PlanarEKF(_cfg(), fast_updates=False).fast_updates is False
