# Companion configuration for the bundled vehicle in 3D (config/vehicle_3d.yaml): its thrust is a curve of the
# command (thrust_curve_factor 0.3), so the map is from the hover thrust, estimated in flight.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
thrust_map:
  kind: hover                        # max_thrust | hover: normalised thrust from the hover thrust
  hover_thrust: 0.31                 # (0.0, 1.0): the 3D vehicle's: c(u) = m g / (40 N) with k = 0.3 gives u = 0.309
  curve_factor: 0.3                  # [0.0, 1.0]: the 3D vehicle's thrust_curve_factor
  estimate_hover: true               # true | false: correct the scale in flight (hover_estimator)
