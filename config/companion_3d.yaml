# Companion configuration for the bundled vehicle in 3D (config/vehicle_3d.yaml): its thrust is a curve of the
# command (thrust_curve_factor 0.3), so the map is from the hover thrust, estimated in flight.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
thrust_map:
  kind: hover                        # max_thrust | hover: max_thrust: scale = max_thrust_n; hover: scale = m g /
                                     #   c(hover_thrust)
  hover_thrust: 0.3088               # (0.0, 1.0): (kind hover) normalised thrust that holds hover (PX4 MPC_THR_HOVER)
  curve_factor: 0.3                  # [0.0, 1.0]: k above (PX4 THR_MDL_FAC); 0: linear
  estimate_hover: true               # true | false: correct the scale in flight from the vertical acceleration
                                     #   (hover_estimator)
