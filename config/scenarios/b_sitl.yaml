# Scenario (b) for a real vehicle (PX4 SIH, tests/sitl): the Lissajous curve through three disks, shifted so
# that it starts at the take-off point: x by -4 m (the curve starts at x = 0), y by +4 m (the disks 4 m above the
# ground, the curve between 1.5 and 6.5 m), started upright in a hover at the curve's first point, and flown at
# half the paper's rates (at the paper's, up to 4 m/s, PX4 SIH's 20 N = 2 g could not keep the barrier rows
# feasible: 6 of 6 flights aborted at t = 0.65 s, docs/sitl-px4.md).
name: b_sitl
description: "track x = -4 + 4 cos(t/2), y = 4 + 2.5 cos(t/4 + pi/4) for one period past three disks of radius 0.6 m"
duration_s: 25.132741228718345   # 8 pi
initial_state: {x_m: 0.0, y_m: 5.77, theta_rad: 0.0, vx_m_s: 0.0, vy_m_s: 0.0, theta_rate_rad_s: 0.0}
reference:
  type: harmonic
  x: {offset_m: -4.0, amplitude_m: 4.0, omega_rad_s: 0.5, phase_rad: 0.0}
  y: {offset_m: 4.0, amplitude_m: 2.5, omega_rad_s: 0.25, phase_rad: 0.7853981633974483}
barrier:
  beta: 1.5
  sigma: {kind: sigma1, k1: 0.15, k2_per_m: 1.0, k3: 0.0}
obstacles:
  - {id: left, kind: static, center_m: [-5.0, 4.0], radius_m: 0.6}
  - {id: middle, kind: static, center_m: [-4.0, 4.0], radius_m: 0.6}
  - {id: right, kind: static, center_m: [-3.0, 4.0], radius_m: 0.6}
world:
  ground_y_m: 0.0
