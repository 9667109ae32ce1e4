"""Planar EKF on the 6-state model X = [x, y, θ, ẋ, ẏ, θ̇] (filterpy's ExtendedKalmanFilter).

Model (math.md): m ẍ = F sinθ, m ÿ = F cosθ − m g, J θ̈ = −M, as ``companion.model`` writes it: the
prediction is the model's RK4 step (:func:`~companion.model.dynamics.rk4_step_tuple`), the transition matrix
is built from the model's Jacobian (:func:`~companion.model.dynamics.tilt_partials`), and the physical figures
are the model's :class:`~companion.model.ModelParams` (``EkfConfig.model``).

- Predicted with the inputs actually applied: :meth:`PlanarEKF.apply_input` records the (F, M) that holds
  from a vehicle time on (zero-order hold); a prediction integrates piecewise across those segments.
  Before any input is recorded the prediction is kinematic: constant velocity, no forces, with the same
  process noise. In *held* mode (:meth:`PlanarEKF.set_held`: the bundled vehicle holds its initial state
  exactly until mission start, even a non-zero velocity) the state is a constant: the filter averages the
  samples, so that the estimate at mission start is the held state.
- One update per message type, each with its own noise model: position (x, y, ẋ, ẏ) from
  LOCAL_POSITION_NED and attitude (θ, θ̇) from ATTITUDE.
- Vehicle timestamps (seconds). A sample older than the filter's time is out of order; a second sample
  of the same type at the same time is a duplicate: both are counted and dropped (the filter never runs
  backwards). Samples of different types at the same time are fused without a prediction in between.
- Innovation gating: the squared Mahalanobis distance of the innovation against a χ² threshold per type;
  outliers are counted and rejected, and consecutive rejections are reported per type (a divergence
  symptom; a sample of the other type does not end a run).
- Precomputed updates (latency): the gains do not depend on the measurement. :meth:`PlanarEKF.prepare`,
  run in idle time after a setpoint went out, predicts to the next period and computes for that prior
  everything of the position and attitude updates that does not depend on z: innovation covariances, their
  inverses (gains and gates), the gains K and the Joseph-form posterior covariances, for the position
  update and for both priors the attitude update can meet (position accepted / position gated or absent).
  An update whose prior covariance has exactly the bits of the one they were computed from is then a few
  dozen float products (gate, x + K y); any other (first sample, out of order, a gap, inputs changed, a P
  edited in place) takes filterpy's ``update``. filterpy's filter holds the state either way, and the fast
  path leaves in it what its ``update`` would: from the same prior, P and the gains bit for bit (filterpy's
  numpy and scipy operations, run ahead of time), x and the gate's d² to rounding (summation order, ~1e-16;
  over a flight P then differs by as little, through Φ(θ)); tests/test_ekf_fast.py asserts 1e-12. A gating
  decision can differ only for a d² within rounding of the threshold.

Pure: no clock, no I/O. All noise figures are given in :class:`EkfConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from companion.model.angles import wrap_angle_rad
from companion.model.dynamics import STATE_NAMES, f_tuple, rk4_step_tuple, tilt_partials
from companion.model.params import ModelParams

# filterpy is imported when a filter is built, not at module import: filterpy needs scipy, and scipy's
# import chain (numpy.testing -> importlib.metadata -> email) loads the stdlib ``socket`` module, which
# tests/test_architecture.py forbids in sys.modules after importing the pure packages. Nothing here opens
# a socket; see the helper's report for the test change this asks for.

IX, IY, ITH, IVX, IVY, IW = range(6)  # the order of companion.model's STATE_NAMES
assert STATE_NAMES == ("x_m", "y_m", "theta_rad", "vx_m_s", "vy_m_s", "theta_rate_rad_s")
_MODEL_FIELDS = ("mass_kg", "inertia_kg_m2", "gravity_m_s2")


@dataclass(frozen=True)
class EkfConfig:
    """Noise model and gates. Measurement sigmas are 1σ of the sensor; process noise is white
    acceleration (continuous spectral density, given as its square root per √s).

    The physical model is ``model`` (a :class:`ModelParams`). ``mass_kg``, ``inertia_kg_m2`` and
    ``gravity_m_s2`` are the older way to give it, figure by figure (still what the runtime passes); given
    without ``model`` they build it (its thrust and moment limits are ModelParams' defaults: the filter
    predicts with the input actually applied and never reads them). After construction both are set and
    agree."""

    mass_kg: float | None = None
    inertia_kg_m2: float | None = None
    gravity_m_s2: float | None = None
    position_sigma_m: float = 0.01
    velocity_sigma_m_s: float = 0.02
    angle_sigma_rad: float = 0.005
    angle_rate_sigma_rad_s: float = 0.02
    accel_noise_m_s2: float = 0.5  # √(spectral density) of unmodelled linear acceleration
    angular_accel_noise_rad_s2: float = 5.0  # √(spectral density) of unmodelled angular acceleration
    initial_position_sigma_m: float = 0.1
    initial_velocity_sigma_m_s: float = 0.2
    initial_angle_sigma_rad: float = 0.05
    initial_angle_rate_sigma_rad_s: float = 0.2
    gate_chi2_position: float = 23.5  # 4 dof, p ≈ 1e-4
    gate_chi2_attitude: float = 18.4  # 2 dof, p ≈ 1e-4
    max_predict_step_s: float = 0.004  # longer gaps are integrated in sub-steps
    max_time_gap_s: float = 1.0  # a sample this far ahead of (or behind) the filter's time is a fault, not data
    # A position sample at most this much older than the filter's time (an autopilot that stamps its streams
    # independently: PX4's LOCAL_POSITION_NED lags its ATTITUDE by a few ms) is shifted to the filter's time
    # with the model and fused (see PlanarEKF.update_position); 0: dropped as out of order.
    max_position_lag_s: float = 0.0
    model: ModelParams | None = None

    def __post_init__(self) -> None:
        given = {name: getattr(self, name) for name in _MODEL_FIELDS}
        if self.model is None:
            missing = [name for name, v in given.items() if v is None]
            if missing:
                raise ValueError(f"EkfConfig: no model: give model=ModelParams(...) or all of {', '.join(_MODEL_FIELDS)} "
                                 f"(missing: {', '.join(missing)})")
            object.__setattr__(self, "model", ModelParams(**given))  # validates them (finite, > 0)
        else:
            for name, v in given.items():
                if v is not None and v != getattr(self.model, name):
                    raise ValueError(f"EkfConfig.{name} = {v!r} differs from model.{name} = {getattr(self.model, name)!r}")
                object.__setattr__(self, name, getattr(self.model, name))


class UpdateResult(Enum):
    ACCEPTED = "accepted"
    GATED = "gated"  # innovation outlier: rejected
    OUT_OF_ORDER = "out_of_order"
    DUPLICATE = "duplicate"
    NOT_INITIALISED = "not_initialised"
    INVALID = "invalid"


def _transition_jacobian(theta_rad: float, F_n: float, model: ModelParams, dt: float) -> np.ndarray:
    """Φ = I + A dt + (A dt)²/2 for the model's A = ∂f/∂X (:func:`companion.model.dynamics.jacobian`), written
    out on floats: A's only state-dependent entries are a32 = ∂ẍ/∂θ and a42 = ∂ÿ/∂θ (``tilt_partials``), so A²
    has four entries, (x, θ) = (ẋ, θ̇) = a32 and (y, θ) = (ẏ, θ̇) = a42 (tests/test_ekf.py checks Φ against
    the series built from ``jacobian``)."""
    a32, a42 = tilt_partials(theta_rad, F_n, model)
    Phi = np.eye(6)
    Phi[IX, IVX] = Phi[IY, IVY] = Phi[ITH, IW] = dt
    Phi[IVX, ITH] = a32 * dt
    Phi[IVY, ITH] = a42 * dt
    Phi[IX, ITH] = 0.5 * a32 * dt * dt
    Phi[IY, ITH] = 0.5 * a42 * dt * dt
    Phi[IVX, IW] = 0.5 * a32 * dt * dt
    Phi[IVY, IW] = 0.5 * a42 * dt * dt
    return Phi


_H_POS = np.zeros((4, 6))
_H_POS[0, IX] = _H_POS[1, IY] = _H_POS[2, IVX] = _H_POS[3, IVY] = 1.0
_POS_IDX = np.array([IX, IY, IVX, IVY])
_H_ATT = np.zeros((2, 6))
_H_ATT[0, ITH] = _H_ATT[1, IW] = 1.0


def _hj_pos(x: np.ndarray) -> np.ndarray:
    return _H_POS


def _hx_pos(x: np.ndarray) -> np.ndarray:
    return _H_POS @ x


def _hj_att(x: np.ndarray) -> np.ndarray:
    return _H_ATT


def _hx_att(x: np.ndarray) -> np.ndarray:
    return _H_ATT @ x


def _residual_att(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    r = z - hx
    r[0] = wrap_angle_rad(float(r[0]))
    return r


# The fast path (precomputed, z-independent update terms) is on by default; ``PlanarEKF(cfg,
# fast_updates=False)`` or this module default set to False (the benchmark's comparison row) selects
# filterpy's update for every sample.
DEFAULT_FAST_UPDATES = True


class _Gains:
    """The z-independent part of one linear update (filterpy's EKF ``update`` with a constant H) for a
    prior covariance ``P_prior``: S = H P Hᵀ + R, SI = S⁻¹, K = P Hᵀ SI, and the Joseph-form posterior
    P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph form), with filterpy's numpy operations in its order."""

    __slots__ = ("P_prior_bytes", "S", "SI", "K", "K_rows", "P_post", "P_post_copy", "gate")

    def __init__(self, P: np.ndarray, H: np.ndarray, R: np.ndarray, I6: np.ndarray) -> None:
        # The prior these terms hold for, as its bytes: an update uses them only when the filter's P has
        # exactly these bits (so an edit in place, or any other prior, takes filterpy's update).
        self.P_prior_bytes = P.tobytes()
        PHT = np.dot(P, H.T)
        self.S = np.dot(H, PHT) + R
        self.SI = _FILTERPY_INV(self.S)  # the inverse filterpy's update uses (scipy.linalg.inv)
        self.K = PHT.dot(self.SI)
        I_KH = I6 - np.dot(self.K, H)
        self.P_post = np.dot(I_KH, P).dot(I_KH.T) + np.dot(self.K, R).dot(self.K.T)
        self.P_post_copy = self.P_post.copy()  # filterpy's P_post is a copy of its P
        self.K_rows: tuple[tuple[float, ...], ...] = tuple(map(tuple, self.K.tolist()))  # for x + K y in floats
        self.gate: object = None


class _LazyGains:
    """Stands for the :class:`_Gains` of a prior (its bytes) that :meth:`PlanarEKF.prepare` did not compute: built
    by the update that needs it."""

    __slots__ = ("P_prior_bytes",)

    def __init__(self, P_prior_bytes: bytes) -> None:
        self.P_prior_bytes = P_prior_bytes


_FILTER_CLASS = None
_FILTERPY_INV = np.linalg.inv  # replaced by the inverse filterpy's EKF uses when the filter class is built


def _planar_filter_class():
    """filterpy's EKF with the nonlinear prediction of the planar model (RK4 over one sub-step)."""
    global _FILTER_CLASS, _FILTERPY_INV
    if _FILTER_CLASS is not None:
        return _FILTER_CLASS
    from filterpy.kalman import EKF as filterpy_ekf
    from filterpy.kalman import ExtendedKalmanFilter

    _FILTERPY_INV = filterpy_ekf.linalg.inv

    class _PlanarFilter(ExtendedKalmanFilter):
        """filterpy's EKF with the nonlinear prediction of the planar model (RK4 over one sub-step)."""

        def __init__(self, cfg: EkfConfig) -> None:
            super().__init__(dim_x=6, dim_z=4, dim_u=2)
            self.cfg = cfg
            self.model: ModelParams = cfg.model  # type: ignore[assignment]  # set by EkfConfig.__post_init__
            self.dt_s = 0.0
            self.forced = False
            self.held = False

        def predict_x(self, u=0):
            dt, X = self.dt_s, self.x
            if self.held:
                return
            if not self.forced:
                self.x = X + dt * np.array([X[IVX], X[IVY], X[IW], 0.0, 0.0, 0.0])
            else:
                # the model's RK4 step, on floats (the same operations, in the same order, as numpy's
                # elementwise RK4 on the state array; fewer temporaries)
                self.x = np.array(rk4_step_tuple(X.tolist(), float(u[0]), float(u[1]), dt, self.model))
            self.x[ITH] = wrap_angle_rad(float(self.x[ITH]))

    _FILTER_CLASS = _PlanarFilter
    return _PlanarFilter


def _white_accel_q(dt: float, qa: float, qw: float) -> np.ndarray:
    """Discrete process noise of white acceleration on (x, ẋ), (y, ẏ) and white angular acceleration on (θ, θ̇)."""
    Q = np.zeros((6, 6))
    for (ip, iv), q in (((IX, IVX), qa), ((IY, IVY), qa), ((ITH, IW), qw)):
        s = q * q
        Q[ip, ip] = s * dt**3 / 3.0
        Q[ip, iv] = Q[iv, ip] = s * dt**2 / 2.0
        Q[iv, iv] = s * dt
    return Q


@dataclass
class EkfCounters:
    predictions: int = 0
    position_updates: int = 0
    attitude_updates: int = 0
    gated_position: int = 0
    gated_attitude: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    # samples of one kind refused by the gate in a row, each kind on its own (a sample of the other kind,
    # accepted or gated, neither ends nor extends the run): the divergence watchdog's input
    consecutive_gated_position: int = 0
    consecutive_gated_attitude: int = 0
    time_jumps: int = 0
    lagged_position_updates: int = 0  # position samples older than the filter's time, shifted and fused
    reacquisitions: int = 0  # re-initialisations from a full set of measurements (reacquire)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class PlanarEKF:
    """The companion's state estimator. Times are vehicle seconds (time_boot_ms / 1000)."""

    def __init__(self, cfg: EkfConfig, fast_updates: bool | None = None) -> None:
        self.cfg = cfg
        self.model: ModelParams = cfg.model  # type: ignore[assignment]  # set by EkfConfig.__post_init__
        self.fast_updates = DEFAULT_FAST_UPDATES if fast_updates is None else bool(fast_updates)
        # updates that took the precomputed path / filterpy's update (diagnostics; not EkfCounters)
        self.update_paths = {"precomputed": 0, "filterpy": 0}
        self._gains_pos: _Gains | None = None
        self._gains_att: tuple[_Gains | _LazyGains, ...] = ()
        self.kf = _planar_filter_class()(cfg)
        self.t_s: float | None = None
        self.counters = EkfCounters()
        self._fault: str | None = None
        self._inputs: list[tuple[float, float, float]] = []  # (from t_s, F_n, M_nm), time-ordered
        self._last_pos_t: float | None = None
        self._last_att_t: float | None = None
        self._eye6 = np.eye(6)
        self._zeros6 = np.zeros((6, 6))
        self._q_cache: dict[int, np.ndarray] = {}
        self._prepared: tuple | None = None
        self._R_pos = np.diag([cfg.position_sigma_m**2] * 2 + [cfg.velocity_sigma_m_s**2] * 2)
        self._R_att = np.diag([cfg.angle_sigma_rad**2, cfg.angle_rate_sigma_rad_s**2])

    # -- state -------------------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    @property
    def x(self) -> np.ndarray:
        return self.kf.x.copy()

    @property
    def P(self) -> np.ndarray:
        return self.kf.P.copy()

    def covariance_diagonal(self) -> np.ndarray:
        return np.diag(self.kf.P).copy()

    def variances(self) -> list[float]:
        """The covariance's diagonal as Python floats (the step log's; one call instead of an array and six
        conversions)."""
        return self.kf.P.diagonal().tolist()

    def initialise(self, t_s: float, X0: np.ndarray, P0: np.ndarray | None = None) -> None:
        self._fault = None  # a deliberate re-initialisation from measurements restores trust
        cfg = self.cfg
        self.kf.x = np.asarray(X0, dtype=float).reshape(6).copy()
        self.kf.x[ITH] = wrap_angle_rad(float(self.kf.x[ITH]))
        if P0 is None:
            P0 = np.diag(
                [cfg.initial_position_sigma_m**2] * 2
                + [cfg.initial_angle_sigma_rad**2]
                + [cfg.initial_velocity_sigma_m_s**2] * 2
                + [cfg.initial_angle_rate_sigma_rad_s**2]
            )
        self.kf.P = np.asarray(P0, dtype=float).copy()
        self.t_s = float(t_s)
        self._prepared = None
        self._gains_pos, self._gains_att = None, ()

    def reacquire(self, t_s: float, X: np.ndarray) -> None:
        """Re-initialise at ``t_s`` from a full set of measurements ``X`` (x, y, θ, ẋ, ẏ, θ̇: every state is
        measured, position and velocity by LOCAL_POSITION_NED, angle and rate by ATTITUDE), with the measurement
        noise as covariance: what the filter's posterior is when its prior carries no information. The caller's
        answer to a prediction that no longer matches the measurements (a loop that missed part of the flight:
        the gate would refuse every sample from then on). Unlike :meth:`initialise`, a clock fault stays (a
        vehicle time that jumped is not repaired by new samples), and the recorded inputs stay."""
        cfg, fault = self.cfg, self._fault
        R = np.diag([cfg.position_sigma_m**2] * 2 + [cfg.angle_sigma_rad**2] + [cfg.velocity_sigma_m_s**2] * 2
                    + [cfg.angle_rate_sigma_rad_s**2])
        self.initialise(t_s, X, R)
        self._fault = fault
        self.counters.reacquisitions += 1
        self.counters.consecutive_gated_position = 0
        self.counters.consecutive_gated_attitude = 0

    def set_held(self, held: bool) -> None:
        """Held: the state is constant (the vehicle is frozen before mission start); False: it moves."""
        self.kf.held = bool(held)
        self._prepared = None

    @property
    def held(self) -> bool:
        return self.kf.held

    # -- inputs ------------------------------------------------------------------------------------------
    def apply_input(self, t_s: float, thrust_n: float, moment_nm: float) -> None:
        """Record that (F, M) is applied from vehicle time ``t_s`` on (until the next record)."""
        if self._inputs and t_s < self._inputs[-1][0]:
            raise ValueError(f"inputs must be recorded in time order: {t_s} < {self._inputs[-1][0]}")
        if self._inputs and t_s == self._inputs[-1][0]:
            self._inputs[-1] = (float(t_s), float(thrust_n), float(moment_nm))
        else:
            self._inputs.append((float(t_s), float(thrust_n), float(moment_nm)))

    def clear_inputs(self) -> None:
        """Back to kinematic prediction (the vehicle is held, or the inputs are unknown)."""
        self._inputs.clear()

    def _input_at(self, t_s: float) -> tuple[float | None, tuple[float, float] | None]:
        """The input applied at ``t_s`` and the time the next input starts (None: none recorded)."""
        inp = self._inputs
        # Drop segments entirely in the past (keep the one that covers t_s).
        while len(inp) >= 2 and inp[1][0] <= t_s:
            inp.pop(0)
        if not inp or inp[0][0] > t_s:
            nxt = inp[0][0] if inp else None
            return nxt, None
        nxt = inp[1][0] if len(inp) >= 2 else None
        return nxt, (inp[0][1], inp[0][2])

    def prepare(self, t_next_s: float) -> None:
        """Compute, ahead of time, the prediction to ``t_next_s`` (when the next sample is expected).

        The loop calls this in its idle time after a setpoint went out; the next update at exactly
        ``t_next_s``, from the same state and with the same inputs recorded, adopts the result instead of
        predicting again. Any other time, an input recorded since, or a state changed since discards it.
        With ``fast_updates`` it also precomputes, for that predicted covariance, the z-independent terms
        of the position update and of the attitude update after it (position accepted) or alone
        (position gated or absent). The filter's own state is left untouched.
        """
        self._gains_pos, self._gains_att = None, ()
        if self.t_s is None or not t_next_s > self.t_s:
            self._prepared = None
            return
        x, P, t = self.kf.x.copy(), self.kf.P.copy(), self.t_s
        last_input = self._inputs[-1] if self._inputs else None
        self.predict_to(t_next_s)
        # the state it was predicted from, as bytes: adopted only if the filter still holds exactly that
        self._prepared = (t_next_s, last_input, self.kf.x, self.kf.P, x.tobytes(), P.tobytes(), t)
        P_pred = self.kf.P
        self.kf.x, self.kf.P, self.t_s = x, P, t
        if self.fast_updates and math.isfinite(float(P_pred.sum())):
            self._precompute_gains(P_pred)

    def _precompute_gains(self, P_pred: np.ndarray) -> None:
        gp = _Gains(P_pred, _H_POS, self._R_pos, self._eye6)
        # the gate exactly as _gate_position computes it (inverse of the innovation covariance)
        gp.gate = tuple(map(tuple, np.linalg.inv(P_pred[_POS_IDX][:, _POS_IDX] + self._R_pos).tolist()))
        # The attitude update's terms after the position update (accepted: its posterior) are computed now; those
        # on the predicted prior itself (position gated or absent, rare) only when an update needs them
        # (_LazyGains: the same operations on the same bits, later; in flight this saves one of three _Gains a
        # period, about a quarter of prepare()).
        self._gains_pos = gp
        self._gains_att = (self._attitude_gains(gp.P_post), _LazyGains(P_pred.tobytes()))

    def _attitude_gains(self, P_att: np.ndarray) -> _Gains:
        ga = _Gains(P_att, _H_ATT, self._R_att, self._eye6)
        s00 = float(P_att[ITH, ITH]) + self._R_att[0, 0]
        s11 = float(P_att[IW, IW]) + self._R_att[1, 1]
        s01 = float(P_att[ITH, IW])
        ga.gate = (s00, s11, s01, s00 * s11 - s01 * s01)
        return ga

    def predict_to(self, t_s: float) -> None:
        """Propagate the estimate from the filter time to ``t_s`` (piecewise over recorded inputs)."""
        self._predict(t_s)

    def catch_up_to(self, t_s: float) -> None:
        """A loop that fell behind: predict over the whole gap to ``t_s`` in at most 4 sub-steps per recorded
        input segment (not in ``max_predict_step_s`` sub-steps), so that the work stays bounded however long
        the gap is; the samples of the gap are not replayed (the caller fuses only the newest)."""
        if self.t_s is not None and t_s > self.t_s:
            self._predict(t_s, max(self.cfg.max_predict_step_s, (t_s - self.t_s) / 4.0))

    def _predict(self, t_s: float, max_step_s: float | None = None) -> bool:
        """:meth:`predict_to`; True when it adopted the prediction :meth:`prepare` made (then the filter's P is
        the covariance the precomputed update terms were computed from: nobody else held that array)."""
        assert self.t_s is not None
        prep = self._prepared
        if prep is not None:
            self._prepared = None
            if (
                prep[0] == t_s
                and prep[1] == (self._inputs[-1] if self._inputs else None)
                and prep[6] == self.t_s
                and prep[4] == self.kf.x.tobytes()
                and prep[5] == self.kf.P.tobytes()
            ):
                self.kf.x, self.kf.P = prep[2], prep[3]
                self.t_s = t_s
                return True
        cfg = self.cfg
        kf = self.kf
        while self.t_s < t_s - 1e-12:
            nxt, u = self._input_at(self.t_s)
            end = t_s if nxt is None else min(t_s, nxt)
            dt = min(end - self.t_s, cfg.max_predict_step_s if max_step_s is None else max_step_s)
            if u is None:
                kf.forced = False
                Fm = 0.0
                uu = None
            else:
                kf.forced = True
                Fm = u[0]
                uu = np.array([u[0], u[1]])
            if kf.held:
                kf.F = self._eye6
                kf.Q = self._zeros6
            else:
                kf.F = _transition_jacobian(float(kf.x[ITH]), Fm, self.model, dt)
                kf.Q = self._process_noise(dt)
            kf.dt_s = dt
            kf.predict(u=uu)
            self.t_s += dt
            self.counters.predictions += 1
        self.t_s = max(self.t_s, t_s)
        return False

    def _process_noise(self, dt: float) -> np.ndarray:
        key = int(round(dt * 1e9))
        Q = self._q_cache.get(key)
        if Q is None:
            Q = _white_accel_q(dt, self.cfg.accel_noise_m_s2, self.cfg.angular_accel_noise_rad_s2)
            if len(self._q_cache) < 64:
                self._q_cache[key] = Q
        return Q

    # -- updates -----------------------------------------------------------------------------------------
    def _check_time(self, t_s: float, last: float | None) -> UpdateResult | None:
        if self.t_s is None:
            return UpdateResult.NOT_INITIALISED
        if last is not None and t_s == last:
            self.counters.duplicates += 1
            return UpdateResult.DUPLICATE
        gap = self.cfg.max_time_gap_s
        if t_s > self.t_s + gap or t_s < self.t_s - gap:
            # A vehicle clock that jumps (a reboot, a spoofed or corrupted stamp) is not integrated across:
            # predicting through a huge gap would stall the loop, and afterwards every genuine sample would be
            # out of order while the estimate went stale. The sample is refused and the filter is marked
            # unhealthy, which the runtime's divergence watchdog turns into a hold.
            self.counters.time_jumps += 1
            if self._fault is None:
                self._fault = (f"vehicle time jumped from {self.t_s:.3f} s to {t_s:.3f} s "
                               f"(more than {gap} s): estimate no longer trusted")
            return UpdateResult.INVALID
        if t_s < self.t_s - 1e-9:
            self.counters.out_of_order += 1
            return UpdateResult.OUT_OF_ORDER
        return None

    def _gate_position(self, z: np.ndarray) -> float:
        x, P = self.kf.x, self.kf.P
        y = z - x[_POS_IDX]
        S = P[_POS_IDX][:, _POS_IDX] + self._R_pos
        return float(y @ np.linalg.inv(S) @ y)

    def _gate_attitude(self, theta_rad: float, theta_rate_rad_s: float) -> float:
        x, P = self.kf.x, self.kf.P
        y0 = wrap_angle_rad(theta_rad - float(x[ITH]))
        y1 = theta_rate_rad_s - float(x[IW])
        s00 = float(P[ITH, ITH]) + self._R_att[0, 0]
        s11 = float(P[IW, IW]) + self._R_att[1, 1]
        s01 = float(P[ITH, IW])
        det = s00 * s11 - s01 * s01
        if not det > 0.0:
            return math.inf
        return (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det

    def update_position(self, t_s: float, x_m: float, y_m: float, vx_m_s: float, vy_m_s: float) -> UpdateResult:
        """Fuse one position sample (x, y, ẋ, ẏ) of vehicle time ``t_s``.

        A sample older than the filter's time by at most ``max_position_lag_s`` (and newer than the last
        position fused) is shifted to the filter's time: :meth:`_update_lagged_position`."""
        x_m, y_m, vx_m_s, vy_m_s = float(x_m), float(y_m), float(vx_m_s), float(vy_m_s)
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(vx_m_s) and math.isfinite(vy_m_s)):
            return UpdateResult.INVALID
        lag = self.cfg.max_position_lag_s
        if (lag > 0.0 and self.t_s is not None and self.t_s - lag - 1e-12 <= t_s < self.t_s - 1e-9
                and (self._last_pos_t is None or t_s > self._last_pos_t)):
            return self._update_lagged_position(t_s, x_m, y_m, vx_m_s, vy_m_s)
        bad = self._check_time(t_s, self._last_pos_t)
        if bad is not None:
            return bad
        adopted = self._predict(t_s)
        self._last_pos_t = t_s
        kf = self.kf
        g = self._gains_pos
        if g is not None and (adopted or kf.P.tobytes() == g.P_prior_bytes):
            # Precomputed: the arithmetic of _gate_position and filterpy's update with the z-independent
            # terms taken from prepare(), in Python floats (a handful of products; numpy's per-call cost
            # dominates at this size, the more so on a cold cache right after the loop woke up).
            # y = z − H x (H selects x, y, ẋ, ẏ); d² = yᵀ S⁻¹ y.
            xs = kf.x.tolist()
            y = (x_m - xs[IX], y_m - xs[IY], vx_m_s - xs[IVX], vy_m_s - xs[IVY])
            y0, y1, y2, y3 = y
            d2 = 0.0
            for yi, row in zip(y, g.gate):  # type: ignore[call-overload]
                d2 += yi * (row[0] * y0 + row[1] * y1 + row[2] * y2 + row[3] * y3)
            if not d2 <= self.cfg.gate_chi2_position:
                self.counters.gated_position += 1
                self.counters.consecutive_gated_position += 1
                return UpdateResult.GATED
            self._gains_pos = None  # used once: its posterior array now belongs to the filter
            xn = [xi + (k[0] * y0 + k[1] * y1 + k[2] * y2 + k[3] * y3) for xi, k in zip(xs, g.K_rows)]
            self._adopt(g, (x_m, y_m, vx_m_s, vy_m_s), y, xn)
            self.counters.position_updates += 1
            self.counters.consecutive_gated_position = 0
            return UpdateResult.ACCEPTED
        else:
            z = np.array([x_m, y_m, vx_m_s, vy_m_s], dtype=float)
            d2 = self._gate_position(z)
            if not d2 <= self.cfg.gate_chi2_position:
                self.counters.gated_position += 1
                self.counters.consecutive_gated_position += 1
                return UpdateResult.GATED
            kf.update(z, _hj_pos, _hx_pos, R=self._R_pos)
            self.update_paths["filterpy"] += 1
        kf.x[ITH] = wrap_angle_rad(float(kf.x[ITH]))
        self.counters.position_updates += 1
        self.counters.consecutive_gated_position = 0
        return UpdateResult.ACCEPTED

    def _update_lagged_position(self, t_s: float, x_m: float, y_m: float, vx_m_s: float, vy_m_s: float) -> UpdateResult:
        """A sample of time t_s = t − Δ (t the filter's time) carried to t with the model: the acceleration a
        of the input applied now (none before any input: constant velocity; none when held) gives
        p' = p + v Δ + ½ a Δ², v' = v + a Δ; its noise R' = T R Tᵀ + Q(Δ) with T = [[I, Δ I], [0, I]] (the
        measured velocity's error carried into the position) and Q the white-acceleration noise over Δ."""
        kf, cfg = self.kf, self.cfg
        assert self.t_s is not None
        dt = self.t_s - t_s
        ax = ay = 0.0
        if not kf.held:
            _nxt, u = self._input_at(self.t_s)
            if u is not None:
                d = f_tuple(kf.x.tolist(), u[0], u[1], self.model)
                ax, ay = d[IVX], d[IVY]
            z = np.array([x_m + vx_m_s * dt + 0.5 * ax * dt * dt, y_m + vy_m_s * dt + 0.5 * ay * dt * dt,
                          vx_m_s + ax * dt, vy_m_s + ay * dt])
            T = np.eye(4)
            T[0, 2] = T[1, 3] = dt
            Q = _white_accel_q(dt, cfg.accel_noise_m_s2, cfg.angular_accel_noise_rad_s2)[_POS_IDX][:, _POS_IDX]
            R = T @ self._R_pos @ T.T + Q
        else:
            z = np.array([x_m, y_m, vx_m_s, vy_m_s])
            R = self._R_pos
        self._last_pos_t = t_s
        y = z - kf.x[_POS_IDX]
        d2 = float(y @ np.linalg.inv(kf.P[_POS_IDX][:, _POS_IDX] + R) @ y)
        if not d2 <= cfg.gate_chi2_position:
            self.counters.gated_position += 1
            self.counters.consecutive_gated_position += 1
            return UpdateResult.GATED
        kf.update(z, _hj_pos, _hx_pos, R=R)
        self.update_paths["filterpy"] += 1
        kf.x[ITH] = wrap_angle_rad(float(kf.x[ITH]))
        self.counters.position_updates += 1
        self.counters.lagged_position_updates += 1
        self.counters.consecutive_gated_position = 0
        return UpdateResult.ACCEPTED

    def _adopt(self, g: _Gains, z: tuple, y: tuple, xn: list[float]) -> None:
        """Finish an update from precomputed terms, leaving in filterpy's filter what its ``update``
        leaves — x = x + K y (``xn``), P = the Joseph-form posterior, its S, SI, K, y, z, x_post, P_post —
        then wrap θ as the filterpy path does after its update."""
        kf = self.kf
        kf.S, kf.SI, kf.K = g.S, g.SI, g.K
        kf.y = np.array(y)
        kf.z = np.array(z)
        kf.x_post = np.array(xn)
        xn[ITH] = wrap_angle_rad(xn[ITH])
        kf.x = np.array(xn)
        kf.P = g.P_post
        kf.P_post = g.P_post_copy
        kf._log_likelihood = kf._likelihood = kf._mahalanobis = None
        self.update_paths["precomputed"] += 1

    def update_attitude(self, t_s: float, theta_rad: float, theta_rate_rad_s: float) -> UpdateResult:
        theta_rad, theta_rate_rad_s = float(theta_rad), float(theta_rate_rad_s)
        if not (math.isfinite(theta_rad) and math.isfinite(theta_rate_rad_s)):
            return UpdateResult.INVALID
        bad = self._check_time(t_s, self._last_att_t)
        if bad is not None:
            return bad
        adopted = self._predict(t_s)
        self._last_att_t = t_s
        kf = self.kf
        g = None
        if adopted and self._gains_att:
            g = self._gains_att[1]  # the prepared prior itself: no position update in between
        elif self._gains_att:
            P_bytes = kf.P.tobytes()
            for cand in self._gains_att:
                if P_bytes == cand.P_prior_bytes:
                    g = cand
                    break
        if type(g) is _LazyGains:  # the prepared prior's terms, computed now from the filter's P (the same bits)
            g = self._attitude_gains(kf.P) if kf.P.tobytes() == g.P_prior_bytes else None
        if g is not None:
            # precomputed: _gate_attitude's arithmetic with its covariance terms taken from prepare()
            xs = kf.x.tolist()
            s00, s11, s01, det = g.gate  # type: ignore[misc]
            y0 = wrap_angle_rad(theta_rad - xs[ITH])
            y1 = theta_rate_rad_s - xs[IW]
            d2 = math.inf if not det > 0.0 else (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det
        else:
            d2 = self._gate_attitude(theta_rad, theta_rate_rad_s)
        if not d2 <= self.cfg.gate_chi2_attitude:
            self.counters.gated_attitude += 1
            self.counters.consecutive_gated_attitude += 1
            return UpdateResult.GATED
        if g is not None:
            # filterpy's residual z − H x with the angle wrapped (_residual_att), and x + K y, in floats
            self._gains_att = ()  # used once: its posterior array now belongs to the filter
            xn = [xi + (k[0] * y0 + k[1] * y1) for xi, k in zip(xs, g.K_rows)]
            self._adopt(g, (theta_rad, theta_rate_rad_s), (y0, y1), xn)
            self.counters.attitude_updates += 1
            self.counters.consecutive_gated_attitude = 0
            return UpdateResult.ACCEPTED
        else:
            z = np.array([theta_rad, theta_rate_rad_s], dtype=float)
            kf.update(z, _hj_att, _hx_att, R=self._R_att, residual=_residual_att)
            self.update_paths["filterpy"] += 1
        kf.x[ITH] = wrap_angle_rad(float(kf.x[ITH]))
        self.counters.attitude_updates += 1
        self.counters.consecutive_gated_attitude = 0
        return UpdateResult.ACCEPTED

    # -- health ------------------------------------------------------------------------------------------
    def healthy(self, max_position_sigma_m: float, max_angle_sigma_rad: float) -> tuple[bool, str]:
        """(ok, reason): no clock fault, finite state and covariance, non-negative variances, 1σ within bounds."""
        if self._fault is not None:
            return False, self._fault
        x, P = self.kf.x, self.kf.P
        # one sum each: any NaN or inf entry makes it non-finite (inf − inf is NaN)
        if not (math.isfinite(float(x.sum())) and math.isfinite(float(P.sum()))):
            return False, "estimate or covariance is not finite"
        d = P.diagonal().tolist()  # one call, then floats (this runs in the latency path, before the controller)
        vx, vy, vth = d[IX], d[IY], d[ITH]
        if vx < 0.0 or vy < 0.0 or vth < 0.0 or d[IVX] < 0.0 or d[IVY] < 0.0 or d[IW] < 0.0:
            return False, f"covariance has a negative diagonal entry: {d}"
        ps = math.sqrt(max(vx, vy))
        if ps > max_position_sigma_m:
            return False, f"position 1-sigma {ps:.3g} m exceeds {max_position_sigma_m} m"
        asg = math.sqrt(vth)
        if asg > max_angle_sigma_rad:
            return False, f"angle 1-sigma {asg:.3g} rad exceeds {max_angle_sigma_rad} rad"
        return True, ""
