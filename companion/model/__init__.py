"""Pure planar quadrotor model: dynamics and parameters (no sockets, no clock, no YAML)."""

from companion.model.dynamics import STATE_NAMES, f, f_tuple, jacobian, rk4_step, rk4_step_tuple, tilt_partials
from companion.model.params import ModelParams

__all__ = ["ModelParams", "STATE_NAMES", "f", "f_tuple", "jacobian", "rk4_step", "rk4_step_tuple", "tilt_partials"]
