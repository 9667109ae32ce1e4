"""Measurement-robust barrier margin from the autopilot's own position accuracy (pure: no clock, no I/O).

The companion's position comes from the autopilot's estimate (PX4: LOCAL_POSITION_NED from EKF2), which can be
off the true position by more than the companion's EKF knows (it trusts those samples). The autopilot reports
how far off it may be: PX4's ESTIMATOR_STATUS ``pos_horiz_accuracy`` and ``pos_vert_accuracy`` (1σ, m; 1 Hz on
its onboard link). Each barrier's radius is widened by

    margin = k · √(σ_h² + σ_v²)      (the plane's x is horizontal, y vertical; k: ``sigma_factor``)

so that a true position within k σ of the estimate stays outside the physical disk whenever the estimate stays
outside the widened one. ArduPilot sends no such accuracy: its EKF_STATUS_REPORT carries normalised innovation
test ratios, mapped to metres by :class:`ArduPilotInnovationScale` (a lower bound of the innovation's size, used
in place of σ). At mission start the margin is its target (``start``); from then on it moves toward its target
at most ``max_rate_m_s`` (a radius that jumps would put an estimate that was safe inside a barrier at once); its
rate is passed to the barrier as the radius rate, which the CBF accounts for. Before any report, and with k = 0,
the margin is 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class MarginConfig:
    sigma_factor: float = 0.0  # k; 0: off
    max_rate_m_s: float = 0.2  # how fast the margin may follow its target
    max_margin_m: float = 2.0  # never more than this (a diverged autopilot estimate is the watchdog's business)


class AccuracyMargin:
    def __init__(self, cfg: MarginConfig) -> None:
        if not (cfg.sigma_factor >= 0.0 and cfg.max_rate_m_s > 0.0 and cfg.max_margin_m >= 0.0):
            raise ValueError(f"margin config {cfg}: sigma_factor >= 0, max_rate_m_s > 0, max_margin_m >= 0")
        self.cfg = cfg
        self.target_m = 0.0
        self.reports = 0
        self.rejected = 0
        self._m = 0.0
        self._t: float | None = None
        self._rate = 0.0
        self.max_margin_seen_m = 0.0

    def report(self, pos_horiz_accuracy_m: float, pos_vert_accuracy_m: float) -> bool:
        """A new accuracy report (1σ, m). Non-finite or negative values are counted and ignored."""
        h, v = float(pos_horiz_accuracy_m), float(pos_vert_accuracy_m)
        if not (math.isfinite(h) and math.isfinite(v) and h >= 0.0 and v >= 0.0):
            self.rejected += 1
            return False
        self.reports += 1
        self.target_m = min(self.cfg.sigma_factor * math.hypot(h, v), self.cfg.max_margin_m)
        return True

    def start(self, t_s: float) -> float:
        """The mission (and with it every barrier) begins at vehicle time ``t_s``: the margin is its target at once,
        not a ramp from 0 (which gave every mission's first 4.2 s less than PX4's 0.84 m on GNSS:
        docs/sitl-px4.md, session 6). No barrier existed before, so no safe estimate is put inside one; a start
        inside a widened disk is refused by the start check. Later reports move it at ``max_rate_m_s`` as before."""
        self._m, self._t, self._rate = self.target_m, t_s, 0.0
        self.max_margin_seen_m = max(self.max_margin_seen_m, self._m)
        return self._m

    def at(self, t_s: float) -> tuple[float, float]:
        """(margin m, its rate m/s) at vehicle time ``t_s`` (non-decreasing times)."""
        if self._t is None or t_s <= self._t:
            self._t = t_s if self._t is None else self._t
            return self._m, self._rate
        dt = t_s - self._t
        step = self.cfg.max_rate_m_s * dt
        d = self.target_m - self._m
        if abs(d) <= step:
            self._m = self.target_m
            self._rate = d / dt
        else:
            self._m += math.copysign(step, d)
            self._rate = math.copysign(self.cfg.max_rate_m_s, d)
        self._t = t_s
        self.max_margin_seen_m = max(self.max_margin_seen_m, self._m)
        return self._m, self._rate


# ---------------------------------------------------------------------------------------------------- ArduPilot
@dataclass(frozen=True)
class ArduPilotInnovationScale:
    """What turns ArduPilot's EKF_STATUS_REPORT figures into metres (EKF3's parameters; its defaults here).

    ``pos_horiz_variance`` and ``pos_vert_variance`` are not variances: ArduPilot sends the square roots of EKF3's
    innovation consistency test ratios (AP_NavEKF3_Outputs.cpp, ``getVariances``: ``posVar = sqrt(posTestRatio)``),

        r_h = |ν_NE| / (G_pos √(S_N + S_E)),   r_v = |ν_D| / (G_hgt √S_D),   G = max(gate % / 100, 1),

    (AP_NavEKF3_PosVelFusion.cpp: ``posTestRatio``, ``hgtTestRatio``), ν the innovation (GPS / baro measurement
    minus the EKF's prediction), S its variance: the state's P plus the measurement's R, R ≥ noise² per axis
    (EK3_POSNE_M_NSE, EK3_ALT_M_NSE). So |ν| = r G √S ≥ r G √(axes) noise: the mapping below is that lower bound
    of the innovation's size in metres, how far the EKF's position was from its last measurement. It is not the
    1σ error of the estimate that PX4's ESTIMATOR_STATUS reports (a GPS that is off together with the EKF gives
    r = 0); it is the one position figure ArduPilot sends, used in its place."""

    pos_gate_percent: float = 500.0   # EK3_POS_I_GATE
    pos_noise_m: float = 0.5          # EK3_POSNE_M_NSE
    hgt_gate_percent: float = 500.0   # EK3_HGT_I_GATE
    hgt_noise_m: float = 2.0          # EK3_ALT_M_NSE (copter's default)

    def horizontal_m(self, pos_horiz_ratio: float) -> float:
        return float(pos_horiz_ratio) * max(0.01 * self.pos_gate_percent, 1.0) * math.sqrt(2.0) * self.pos_noise_m

    def vertical_m(self, pos_vert_ratio: float) -> float:
        return float(pos_vert_ratio) * max(0.01 * self.hgt_gate_percent, 1.0) * self.hgt_noise_m


ARDUPILOT_SCALE_PARAMS = {"EK3_POS_I_GATE": "pos_gate_percent", "EK3_POSNE_M_NSE": "pos_noise_m",
                          "EK3_HGT_I_GATE": "hgt_gate_percent", "EK3_ALT_M_NSE": "hgt_noise_m"}
