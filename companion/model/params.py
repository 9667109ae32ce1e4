"""Physical parameters of the planar quadrotor (SI units, names carry them)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ModelParams:
    """Planar quadrotor: ``m ẍ = F sinθ, m ÿ = F cosθ − m g, J θ̈ = −M``, ``0 ≤ F ≤ F_max``, ``|M| ≤ M_max``."""

    mass_kg: float = 1.0
    inertia_kg_m2: float = 0.25
    max_thrust_n: float = 40.0
    max_moment_nm: float = 20.0
    gravity_m_s2: float = 9.81
    # a quadrotor's pitch moment comes from its rotors' thrust differences: |M| <= arm · min(F, F_max − F)
    # (thrust_limited_moment_nm); 0: no such bound, the box |M| <= M_max alone (the paper's vehicle)
    moment_arm_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "inertia_kg_m2", "max_thrust_n", "max_moment_nm", "gravity_m_s2"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ModelParams.{name} = {value!r}: must be a finite number")
            if value <= 0.0:
                raise ValueError(f"ModelParams.{name} = {value!r}: must be > 0 (allowed: (0, inf))")

        if isinstance(self.moment_arm_m, bool) or not isinstance(self.moment_arm_m, (int, float)) \
                or not math.isfinite(self.moment_arm_m) or self.moment_arm_m < 0.0:
            raise ValueError(f"ModelParams.moment_arm_m = {self.moment_arm_m!r}: must be a finite number >= 0 "
                             "(allowed: [0, inf); 0: no thrust-dependent moment bound)")

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


MIN_MOMENT_FRACTION = 1e-3  # the bound never goes below this fraction of M_max (the QP needs a non-empty box)


def thrust_limited_moment_nm(arm_m: float, thrust_n: float, max_thrust_n: float, max_moment_nm: float) -> float:
    """The largest |M| a quadrotor can add at total thrust F: ``min(M_max, arm · min(F, F_max − F))``.

    Two rotor pairs with thrusts a, b in [0, F_max/2] each give F = a + b and M = arm (a − b); for a given F the
    difference is largest with one pair at 0 or at F_max/2, so |M| ≤ arm · min(F, F_max − F) (PX4 SIH:
    sih.cpp's M_pitch = L_PITCH T_MAX (u0 − u1 + u2 − u3), F = T_MAX Σu, u in [0, 1]: arm = L_PITCH,
    F_max = 4 T_MAX). ``arm_m`` 0: the box alone. Never below MIN_MOMENT_FRACTION · M_max."""
    if arm_m <= 0.0:
        return max_moment_nm
    f = min(max(thrust_n, 0.0), max_thrust_n)
    return max(min(max_moment_nm, arm_m * min(f, max_thrust_n - f)), MIN_MOMENT_FRACTION * max_moment_nm)
