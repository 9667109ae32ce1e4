"""Seeded sensor noise and bias, in the paper's frame (converted to NED at the MAVLink edge)."""

from __future__ import annotations

import numpy as np

from sim_vehicle.config import SensorConfig

_BLOCK = 2048  # noise samples drawn per refill: one numpy call for many periods


class Sensors:
    """Noisy measurements of the true state. One numpy Generator, drawn in blocks for speed."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self._sigma = np.array(
            [cfg.position_noise_m, cfg.position_noise_m, cfg.velocity_noise_m_s, cfg.velocity_noise_m_s,
             cfg.angle_noise_rad, cfg.angular_rate_noise_rad_s]
        )
        self._bias = (cfg.position_bias_m[0], cfg.position_bias_m[1], cfg.velocity_bias_m_s[0],
                      cfg.velocity_bias_m_s[1], cfg.angle_bias_rad, cfg.angular_rate_bias_rad_s)
        self._block: list[tuple[float, ...]] = []
        self._i = 0

    def reseed(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._block = []
        self._i = 0

    def _next_noise(self) -> tuple[float, ...]:
        if self._i >= len(self._block):
            draws = self.rng.standard_normal((_BLOCK, 6)) * self._sigma
            self._block = [tuple(row) for row in draws.tolist()]
            self._i = 0
        n = self._block[self._i]
        self._i += 1
        return n

    def measure(self, state: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
        """(x, y, vx, vy, theta, theta_rate) measured, paper frame."""
        x, y, th, vx, vy, w = state
        n = self._next_noise()
        b = self._bias
        return (x + b[0] + n[0], y + b[1] + n[1], vx + b[2] + n[2], vy + b[3] + n[3], th + b[4] + n[4],
                w + b[5] + n[5])


class Sensors3D:
    """Noisy measurements of the 3D state: the same sigmas per axis (position and velocity on north, east,
    down; angle on roll, pitch, yaw; rate on p, q, r). The biases are the paper's (in-plane): position and
    velocity along the plane's +x (u) and up, angle and rate on θ = −pitch. One Generator, drawn in blocks."""

    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, un: float, ue: float) -> None:
        self.cfg = cfg
        self.rng = rng
        p, v, a, r = cfg.position_noise_m, cfg.velocity_noise_m_s, cfg.angle_noise_rad, cfg.angular_rate_noise_rad_s
        self._sigma = np.array([p, p, p, v, v, v, a, a, a, r, r, r])
        pb, vb = cfg.position_bias_m, cfg.velocity_bias_m_s
        self._bias = (pb[0] * un, pb[0] * ue, -pb[1], vb[0] * un, vb[0] * ue, -vb[1], 0.0, -cfg.angle_bias_rad, 0.0,
                      0.0, -cfg.angular_rate_bias_rad_s, 0.0)
        self._block: list[tuple[float, ...]] = []
        self._i = 0

    def reseed(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._block = []
        self._i = 0

    def measure(self, truth: tuple[float, ...]) -> tuple[float, ...]:
        """truth and result: (north, east, down, vn, ve, vd, roll, pitch, yaw, p, q, r)."""
        if self._i >= len(self._block):
            draws = self.rng.standard_normal((_BLOCK, 12)) * self._sigma
            self._block = [tuple(row) for row in draws.tolist()]
            self._i = 0
        n = self._block[self._i]
        self._i += 1
        b = self._bias
        return tuple(t + bb + nn for t, bb, nn in zip(truth, b, n))
