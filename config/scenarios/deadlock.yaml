# Issue 16's deadlock: a setpoint straight above the start, from rest, with a static disk almost exactly on the
# straight line between them (0.05 m off it). Without the escape (controller.yaml escape.enabled: false) the
# vehicle rises, stops under the disk and stays there, ~3.8 m short of the goal; with it, it goes round.
name: deadlock
description: "hover at (0, 5) from rest at the origin; a disk of radius 1 m at (0.05, 2.5), 0.05 m off the line"
duration_s: 15.0
initial_state: {x_m: 0.0, y_m: 0.0, theta_rad: 0.0, vx_m_s: 0.0, vy_m_s: 0.0, theta_rate_rad_s: 0.0}
reference:
  type: setpoint
  x_m: 0.0
  y_m: 5.0
barrier:
  beta: 1.5
  sigma: {kind: sigma1, k1: 0.4, k2_per_m: 1.0, k3: 0.0}
obstacles:
  - id: disk
    kind: static
    center_m: [0.05, 2.5]
    radius_m: 1.0
world:
  ground_y_m: -10.0
