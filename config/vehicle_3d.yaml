# The bundled vehicle in 3D (sim-vehicle --config config/vehicle_3d.yaml): a 6-DOF rigid body with per-axis
# body-rate loops and a nonlinear thrust curve, flying the scenario's plane placed in NED by `plane`.
# Every key not given here has the default of config/vehicle.yaml.
vehicle:
  dynamics: 3d                 # planar | 3d
plane:                         # where the scenario's plane lies in NED
  heading_rad: 0.0             # [-pi, pi]: the plane's +x is u = (cos h, sin h) in (north, east)
  offset_m: 0.0                # the plane's offset along e = (-sin h, cos h) (right of u)
dynamics_3d:
  roll_inertia_kg_m2: 0.25     # (0, inf): body x (pitch: vehicle.inertia_kg_m2)
  yaw_inertia_kg_m2: 0.45      # (0, inf): body z
  roll_rate_tau_s: 0.02        # (0, 1]: roll rate loop (pitch: vehicle.rate_loop_tau_s)
  yaw_rate_tau_s: 0.05         # (0, 1]
  roll_moment_max_nm: 20.0     # (0, inf)
  yaw_moment_max_nm: 5.0       # (0, inf)
  thrust_curve_factor: 0.3     # [0, 1]: F = thrust_max_n * thrust_scale * ((1-k) u + k u^2)
  lateral_wind_n: 0.0          # constant force along +e (N)
  gust:                        # lateral step gust along +e during [start_s, start_s + duration_s) of mission time
    force_n: 0.0
    start_s: 2.0               # [0, inf)
    duration_s: 1.0            # [0, inf)
  initial_roll_rad: 0.0        # [-1.5, 1.5]: initial errors at mission start (held before it too)
  initial_yaw_error_rad: 0.0   # [-pi, pi]: yaw - heading_rad
  initial_lateral_m: 0.0       # offset from the plane along e
autopilot:
  profile: px4                 # px4 | ardupilot
