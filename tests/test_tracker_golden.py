"""The obstacle tracker on filterpy's KalmanFilter and filterpy's constant-acceleration model gives the same
results as the tracker it replaced (its own F and Q, its own innovation gate), on a recorded sequence.

tests/data/tracker_golden.npz was written by the replaced implementation (commit 35ecb14) from the sequence
it holds: scenario (c)'s disk at rest, then circling at full speed from t = 0.4 s (the track is gated three
times in a row and re-acquired), 250 Hz with seeded noise, two outliers in a row and a lone one (gated), a
duplicate, an out-of-order and a non-finite sample, and a 0.3 s gap. Per sample: accepted?, then the estimate
2 ms later: centre, velocity, acceleration, position sigma.
"""

from pathlib import Path

import numpy as np

from companion.estimation.tracker import ObstacleTracker, StaleTrackError, TrackerConfig, _process_noise, _transition

GOLDEN = Path(__file__).resolve().parent / "data" / "tracker_golden.npz"


def _replay(inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tr = ObstacleTracker(101, TrackerConfig())
    out = []
    for t, x, y, vx, vy in inputs:
        ok = tr.update(t, x, y, vx, vy)
        try:
            e = tr.estimate(t + 0.002)
            est = [*e.center_m, *e.velocity_m_s, *e.accel_m_s2, e.position_sigma_m]
        except StaleTrackError:
            est = [np.nan] * 7
        out.append([float(ok), *est])
    return np.array(out), np.array([tr.samples, tr.reacquired, tr.gated, tr.duplicates, tr.out_of_order])


def test_same_results_as_the_replaced_tracker_on_the_recorded_sequence():
    g = np.load(GOLDEN)
    out, counters = _replay(g["inputs"])
    np.testing.assert_array_equal(counters, g["counters"])  # samples, re-acquisitions, gated, duplicates, out of order
    np.testing.assert_array_equal(out[:, 0], g["outputs"][:, 0])  # each sample accepted or dropped alike
    np.testing.assert_allclose(out[:, 1:], g["outputs"][:, 1:], rtol=1e-12, atol=1e-12)
    assert g["counters"][1] == 1 and g["counters"][2] >= 5  # the sequence does exercise the gate and re-acquisition


def test_model_matrices_are_the_constant_acceleration_ones():
    dt, q = 0.004, 0.5
    F = _transition(dt)
    golden_f = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(F[:3, :3], golden_f)
    np.testing.assert_array_equal(F[3:, 3:], golden_f)
    assert not F[:3, 3:].any() and not F[3:, :3].any()
    Q = _process_noise(dt, q)
    qa = q * q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                           [dt**3 / 6, dt**2 / 2, dt]])
    np.testing.assert_allclose(Q[:3, :3], qa, rtol=1e-15)
    np.testing.assert_allclose(Q[3:, 3:], qa, rtol=1e-15)
    assert not Q[:3, 3:].any()
    # integrating white jerk: the acceleration's variance grows as q² dt
    assert Q[2, 2] == q * q * dt
