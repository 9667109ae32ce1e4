"""Seeded sensor noise and bias, in the paper's frame (converted to NED at the MAVLink edge)."""

from __future__ import annotations

import numpy as np

from sim_vehicle.config import SensorConfig

_BLOCK = 2048  # noise samples drawn per refill: one numpy call for many periods


class NoiseStream:
    """Gaussian noise rows (scaled by ``sigma``) as a function of the seed and the row index alone: row j is
    the j-th row of one Generator's sequence, drawn in blocks. ``at(j)`` for the rows in order costs what
    drawing them in order costs; going back restarts the sequence (needs a seed, not a Generator)."""

    def __init__(self, seed: object, sigma: np.ndarray) -> None:
        self._seed = seed
        self._sigma = sigma
        self._restart()

    def _restart(self) -> None:
        self._rng = np.random.default_rng(self._seed)  # type: ignore[arg-type]
        self._block: list[tuple[float, ...]] = []
        self._base = 0  # index of _block[0]

    def at(self, j: int) -> tuple[float, ...]:
        if j < self._base:
            if isinstance(self._seed, np.random.Generator):
                raise ValueError(f"noise row {j}: cannot go back to it from row {self._base} with a Generator")
            self._restart()
        while j >= self._base + len(self._block):
            self._base += len(self._block)
            draws = self._rng.standard_normal((_BLOCK, len(self._sigma))) * self._sigma
            self._block = [tuple(row) for row in draws.tolist()]
        return self._block[j - self._base]


class Sensors:
    """Noisy measurements of the true state. One numpy Generator, drawn in blocks for speed."""

    def __init__(self, cfg: SensorConfig, seed: object) -> None:
        self.cfg = cfg
        self._sigma = np.array(
            [cfg.position_noise_m, cfg.position_noise_m, cfg.velocity_noise_m_s, cfg.velocity_noise_m_s,
             cfg.angle_noise_rad, cfg.angular_rate_noise_rad_s]
        )
        self._bias = (cfg.position_bias_m[0], cfg.position_bias_m[1], cfg.velocity_bias_m_s[0],
                      cfg.velocity_bias_m_s[1], cfg.angle_bias_rad, cfg.angular_rate_bias_rad_s)
        self.reseed(seed)

    def reseed(self, seed: object) -> None:
        """A new noise sequence (a SeedSequence, an int or a Generator); the next row is its row 0."""
        self._stream = NoiseStream(seed, self._sigma)
        self._j = 0

    def measure(self, state: tuple[float, ...], row: int | None = None) -> tuple[float, float, float, float, float, float]:
        """(x, y, vx, vy, theta, theta_rate) measured, paper frame, with noise row ``row`` of the sequence
        (None: the row after the last one used)."""
        x, y, th, vx, vy, w = state
        j = self._j if row is None else row
        n = self._stream.at(j)
        self._j = j + 1
        b = self._bias
        return (x + b[0] + n[0], y + b[1] + n[1], vx + b[2] + n[2], vy + b[3] + n[3], th + b[4] + n[4],
                w + b[5] + n[5])


class Sensors3D:
    """Noisy measurements of the 3D state: the same sigmas per axis (position and velocity on north, east,
    down; angle on roll, pitch, yaw; rate on p, q, r). The biases are the paper's (in-plane): position and
    velocity along the plane's +x (u) and up, angle and rate on θ = −pitch. One Generator, drawn in blocks."""

    def __init__(self, cfg: SensorConfig, seed: object, un: float, ue: float) -> None:
        self.cfg = cfg
        p, v, a, r = cfg.position_noise_m, cfg.velocity_noise_m_s, cfg.angle_noise_rad, cfg.angular_rate_noise_rad_s
        self._sigma = np.array([p, p, p, v, v, v, a, a, a, r, r, r])
        pb, vb = cfg.position_bias_m, cfg.velocity_bias_m_s
        self._bias = (pb[0] * un, pb[0] * ue, -pb[1], vb[0] * un, vb[0] * ue, -vb[1], 0.0, -cfg.angle_bias_rad, 0.0,
                      0.0, -cfg.angular_rate_bias_rad_s, 0.0)
        self.reseed(seed)

    def reseed(self, seed: object) -> None:
        """A new noise sequence (a SeedSequence, an int or a Generator); the next row is its row 0."""
        self._stream = NoiseStream(seed, self._sigma)
        self._j = 0

    def measure(self, truth: tuple[float, ...], row: int | None = None) -> tuple[float, ...]:
        """truth and result: (north, east, down, vn, ve, vd, roll, pitch, yaw, p, q, r); noise row ``row``
        (None: the row after the last one used)."""
        j = self._j if row is None else row
        n = self._stream.at(j)
        self._j = j + 1
        b = self._bias
        return tuple(t + bb + nn for t, bb, nn in zip(truth, b, n))
