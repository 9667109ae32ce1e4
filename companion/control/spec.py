"""The core's own spec types for what a scenario gives the controller: references, barriers, obstacles.

Plain frozen dataclasses, owned by the pure core. The configuration layer (``companion.config.scenario``)
validates a scenario file and builds these; the core never imports the configuration layer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class HarmonicAxis:
    """p(t) = offset_m + amplitude_m * cos(omega_rad_s * t + phase_rad)."""

    offset_m: float = 0.0
    amplitude_m: float = 0.0
    omega_rad_s: float = 0.0
    phase_rad: float = 0.0


@dataclass(frozen=True)
class HarmonicMotion:
    x: HarmonicAxis
    y: HarmonicAxis


@dataclass(frozen=True)
class SetpointReference:
    x_m: float
    y_m: float
    type: Literal["setpoint"] = "setpoint"


@dataclass(frozen=True)
class HarmonicReference:
    motion: HarmonicMotion
    type: Literal["harmonic"] = "harmonic"


@dataclass(frozen=True)
class SigmaConfig:
    """σ of the augmented barrier: kind sigma1 | sigma2 | none, gains k1, k2 (1/m), k3."""

    kind: Literal["sigma1", "sigma2", "none"]
    k1: float
    k2_per_m: float
    k3: float


@dataclass(frozen=True)
class BarrierConfig:
    """β (> 1) and σ of one obstacle's augmented barrier."""

    beta: float
    sigma: SigmaConfig


@dataclass(frozen=True)
class ObstacleConfig:
    id: str
    kind: Literal["static", "moving"]
    radius_m: float
    barrier: BarrierConfig
    center_m: tuple[float, float] | None = None  # static obstacles
    mavlink_sysid: int | None = None  # moving obstacles
    motion: HarmonicMotion | None = None  # moving obstacles (vehicle world / perfect-information sim)
    radius_rate_m_s: float = 0.0  # b(t) = radius_m + radius_rate_m_s t + radius_accel_m_s2 t^2 / 2
    radius_accel_m_s2: float = 0.0

    @property
    def radius_varies(self) -> bool:
        return self.radius_rate_m_s != 0.0 or self.radius_accel_m_s2 != 0.0

    def radius_at(self, t_s: float) -> tuple[float, float, float]:
        """(b, ḃ, b̈) at mission time t_s (m, m/s, m/s²)."""
        bdd = self.radius_accel_m_s2
        return (self.radius_m + self.radius_rate_m_s * t_s + 0.5 * bdd * t_s * t_s,
                self.radius_rate_m_s + bdd * t_s, bdd)
