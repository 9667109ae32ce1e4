"""Moving obstacles: a constant-acceleration Kalman filter per obstacle from its LOCAL_POSITION_NED.

State per axis (x, y): position, velocity, acceleration; measured: position and velocity. White jerk
drives the acceleration. The tracker gives the centre, ċ and c̈ that the time-varying barrier needs.

The filter is filterpy's: ``KalmanFilter`` (predict, update, the innovation's Mahalanobis distance for the
gate), with the model from ``filterpy.common``: ``kinematic_state_transition`` (constant acceleration, per
axis) and ``Q_continuous_white_noise`` (the discretised white-jerk process noise). What is ours is the
bookkeeping around it: variable sample intervals, the gate, re-acquisition and staleness.

A track is stale when its last *accepted* sample is older than ``stale_after_s`` (vehicle time) at the
time it is asked for: :meth:`ObstacleTracker.estimate` then raises :class:`StaleTrackError`. A stale
obstacle is an error for the runtime to act on, never an obstacle that silently vanished.

Gating and re-acquisition: a sample whose innovation fails the χ² gate is rejected and counted. After
``reacquire_after_gated`` rejections in a row the track is re-initialised from the latest sample (and
counted): a lone outlier is dropped, but a real manoeuvre the model did not foresee (the bundled world's
obstacles start moving from rest at mission start, at once at full speed) is re-acquired within a few
samples instead of leaving the track extrapolating blind.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

# filterpy (and with it scipy, whose import chain loads the stdlib ``socket`` module) is imported when a
# tracker is built: see companion/estimation/ekf.py.


class StaleTrackError(RuntimeError):
    """An obstacle's track has no recent sample (or none at all)."""


@dataclass(frozen=True)
class TrackerConfig:
    position_sigma_m: float = 0.01
    velocity_sigma_m_s: float = 0.02
    jerk_noise_m_s3: float = 0.5  # √(spectral density) of the white jerk
    initial_acceleration_sigma_m_s2: float = 2.0
    stale_after_s: float = 0.5
    gate_chi2: float = 23.5  # 4 dof (x, y, vx, vy)
    reacquire_after_gated: int = 3


@dataclass(frozen=True)
class ObstacleEstimate:
    sysid: int
    t_s: float
    center_m: tuple[float, float]
    velocity_m_s: tuple[float, float]
    accel_m_s2: tuple[float, float]
    position_sigma_m: float


# state order: [x, vx, ax, y, vy, ay] (filterpy's order_by_dim)
_H = np.zeros((4, 6))
_H[0, 0] = _H[1, 3] = _H[2, 1] = _H[3, 4] = 1.0


@functools.cache
def _filterpy_model():
    from filterpy.common import Q_continuous_white_noise, kinematic_state_transition

    return kinematic_state_transition, Q_continuous_white_noise


def _transition(dt: float) -> np.ndarray:
    """Constant acceleration over ``dt`` in x and in y (block diagonal)."""
    f = _filterpy_model()[0](2, dt)
    F = np.zeros((6, 6))
    F[:3, :3] = f
    F[3:, 3:] = f
    return F


@functools.lru_cache(maxsize=256)
def _model(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) for one interval, read-only and cached by the exact interval: stamps are whole milliseconds of
    vehicle time, so a stream has only a handful of distinct intervals (filterpy builds Q with scipy's
    block_diag, about ten times the cost of the filter's arithmetic)."""
    F, Q = _transition(dt), _process_noise(dt, q)
    F.setflags(write=False)
    Q.setflags(write=False)
    return F, Q


def _process_noise(dt: float, q: float) -> np.ndarray:
    """White jerk of spectral density q² over ``dt``, in x and in y."""
    return _filterpy_model()[1](dim=3, dt=dt, spectral_density=q * q, block_size=2, order_by_dim=True)


class ObstacleTracker:
    """One moving obstacle (MAVLink sysid), tracked in the plane from vehicle-time-stamped samples."""

    def __init__(self, sysid: int, cfg: TrackerConfig) -> None:
        self.sysid = sysid
        self.cfg = cfg
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=6, dim_z=4)
        self.kf.H = _H.copy()
        self.kf.R = np.diag([cfg.position_sigma_m**2, cfg.position_sigma_m**2, cfg.velocity_sigma_m_s**2, cfg.velocity_sigma_m_s**2])
        self.t_s: float | None = None  # filter time (last sample, accepted or not)
        self.accepted_t_s: float | None = None  # last accepted sample: what staleness is measured from
        self.samples = 0
        self.reacquired = 0
        self._consecutive_gated = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.gated = 0
        self._gate_distance = float(np.sqrt(cfg.gate_chi2))

    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def restart(self) -> None:
        """Forget the track (the counters stay): the next sample initialises it again."""
        self.t_s = None
        self.accepted_t_s = None
        self._consecutive_gated = 0

    def update(self, t_s: float, x_m: float, y_m: float, vx_m_s: float, vy_m_s: float) -> bool:
        """Fuse one sample; returns False if it was dropped (out of order, duplicate, non-finite, gated)."""
        z = np.array([x_m, y_m, vx_m_s, vy_m_s], dtype=float)
        if not np.all(np.isfinite(z)):
            return False
        cfg = self.cfg
        if self.t_s is None:
            self._init(t_s, z)
            return True
        if t_s == self.t_s:
            self.duplicates += 1
            return False
        if t_s < self.t_s:
            self.out_of_order += 1
            return False
        dt = t_s - self.t_s
        F, Q = _model(dt, cfg.jerk_noise_m_s3)
        kf = self.kf
        kf.predict(F=F, Q=Q)
        self.t_s = float(t_s)
        kf.update(z)
        # the χ² gate on filterpy's innovation distance; a gated sample leaves the prediction as it was
        if not kf.mahalanobis <= self._gate_distance:
            kf.x, kf.P = kf.x_prior.copy(), kf.P_prior.copy()
            self.gated += 1
            self._consecutive_gated += 1
            if self._consecutive_gated >= cfg.reacquire_after_gated:
                self.reacquired += 1
                self._init(t_s, z)
                return True
            return False
        self.samples += 1
        self.accepted_t_s = float(t_s)
        self._consecutive_gated = 0
        return True

    def _init(self, t_s: float, z: np.ndarray) -> None:
        cfg = self.cfg
        self.kf.x = np.array([z[0], z[2], 0.0, z[1], z[3], 0.0])
        a2 = cfg.initial_acceleration_sigma_m_s2**2
        p2, v2 = cfg.position_sigma_m**2, cfg.velocity_sigma_m_s**2
        self.kf.P = np.diag([p2, v2, a2, p2, v2, a2])
        self.t_s = float(t_s)
        self.accepted_t_s = float(t_s)
        self.samples += 1
        self._consecutive_gated = 0

    def age_s(self, t_s: float) -> float:
        return float("inf") if self.accepted_t_s is None else t_s - self.accepted_t_s

    def is_stale(self, t_s: float) -> bool:
        return self.age_s(t_s) > self.cfg.stale_after_s

    def estimate(self, t_s: float) -> ObstacleEstimate:
        """The obstacle at vehicle time ``t_s``, extrapolated with constant acceleration from the last sample."""
        if self.t_s is None:
            raise StaleTrackError(f"obstacle sysid {self.sysid}: no LOCAL_POSITION_NED received yet")
        age = self.age_s(t_s)
        if age > self.cfg.stale_after_s:
            raise StaleTrackError(
                f"obstacle sysid {self.sysid}: last accepted sample {age:.3f} s old (limit {self.cfg.stale_after_s} s)"
            )
        age = t_s - self.t_s
        dt = max(age, 0.0)
        x = _transition(dt) @ self.kf.x
        P = self.kf.P
        return ObstacleEstimate(
            sysid=self.sysid,
            t_s=t_s,
            center_m=(float(x[0]), float(x[3])),
            velocity_m_s=(float(x[1]), float(x[4])),
            accel_m_s2=(float(x[2]), float(x[5])),
            position_sigma_m=float(np.sqrt(max(P[0, 0], P[3, 3]))),
        )
