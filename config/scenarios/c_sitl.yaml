# Scenario (c) for a real vehicle (PX4 SIH, tests/sitl): the circle shared with a moving disk, shifted so that
# it starts at the take-off point: x by -2.5 m (the circle starts at x = 0), y by +4 m (between 1.5 and 6.5 m
# above the ground), started upright in a hover. The disk's positions are sent over MAVLink (sysid 101, like
# the bundled vehicle's world; in tests/sitl by the harness's world process), frozen until OFFBOARD.
name: c_sitl
description: "track x = -2.5 + 2.5 cos t, y = 4 + 2.5 sin t; a disk of radius 0.5 m circles at 0.5 rad/s from angle pi"
duration_s: 25.0
initial_state: {x_m: 0.0, y_m: 4.0, theta_rad: 0.0, vx_m_s: 0.0, vy_m_s: 0.0, theta_rate_rad_s: 0.0}
reference:
  type: harmonic
  x: {offset_m: -2.5, amplitude_m: 2.5, omega_rad_s: 1.0, phase_rad: 0.0}
  y: {offset_m: 4.0, amplitude_m: 2.5, omega_rad_s: 1.0, phase_rad: -1.5707963267948966}
barrier:
  beta: 2.0
  sigma: {kind: sigma1, k1: 0.2, k2_per_m: 1.0, k3: 0.0}
obstacles:
  - id: mover
    kind: moving
    radius_m: 0.5
    mavlink_sysid: 101
    motion:   # centre = (-2.5, 4) + 2.5 (cos(0.5 t + pi), sin(0.5 t + pi))
      x: {offset_m: -2.5, amplitude_m: 2.5, omega_rad_s: 0.5, phase_rad: 3.141592653589793}
      y: {offset_m: 4.0, amplitude_m: 2.5, omega_rad_s: 0.5, phase_rad: 1.5707963267948966}
world:
  ground_y_m: 0.0
