# Scenario (a) for a real vehicle (PX4 / ArduPilot SITL or hardware): the paper's setpoint regulation past one
# static obstacle, lifted 3 m above the local origin (the ground at take-off) and started upright in a hover,
# since a real quadrotor cannot start on its side. Take off to about (0, 3) in the plane and hold there first
# (README "Flying PX4 / ArduPilot SITL"); the companion then flies from wherever the vehicle is.
name: a_sitl
description: "hover at (6, 9) from a hover at (0, 3); a disk of radius 1.5 m at (3, 6) blocks the way; ground at y = 0"
duration_s: 12.0
initial_state: {x_m: 0.0, y_m: 3.0, theta_rad: 0.0, vx_m_s: 0.0, vy_m_s: 0.0, theta_rate_rad_s: 0.0}
reference:
  type: setpoint
  x_m: 6.0
  y_m: 9.0
barrier:
  beta: 1.5
  sigma: {kind: sigma1, k1: 1.0, k2_per_m: 1.0, k3: 0.0}
obstacles:
  - id: disk
    kind: static
    center_m: [3.0, 6.0]
    radius_m: 1.5
world:
  ground_y_m: 0.0
