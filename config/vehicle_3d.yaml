# The bundled vehicle in 3D (sim-vehicle --config config/vehicle_3d.yaml): a 6-DOF rigid body with per-axis
# body-rate loops and a nonlinear thrust curve, flying the scenario's plane placed in NED by `plane`.
# Every key not given here has the default of config/vehicle.yaml.
vehicle:
  dynamics: 3d                       # planar | 3d: 3d: a 6-DOF rigid body (dynamics_3d, config/vehicle_3d.yaml)
plane:                         # where the scenario's plane lies in NED
  heading_rad: 0.0                   # [rad] [-3.141592653589793, 3.141592653589793]: the plane's +x is u = (cos h,
                                     #   sin h) in (north, east)
  offset_m: 0.0                      # [m] (-inf, inf): the plane's offset along e = (-sin h, cos h) (right of u)
dynamics_3d:
  roll_inertia_kg_m2: 0.25           # [kg m^2] (0.0, inf): body x (pitch: vehicle.inertia_kg_m2, body y)
  yaw_inertia_kg_m2: 0.45            # [kg m^2] (0.0, inf): body z
  roll_rate_tau_s: 0.02              # [s] (0.0, 1.0]: roll rate loop (pitch: vehicle.rate_loop_tau_s)
  yaw_rate_tau_s: 0.05               # [s] (0.0, 1.0]: yaw rate loop
  roll_moment_max_nm: 20.0           # [N m] (0.0, inf): roll moment clip
  yaw_moment_max_nm: 5.0             # [N m] (0.0, inf): yaw moment clip
  thrust_curve_factor: 0.3           # [0.0, 1.0]: F = thrust_max_n * thrust_scale * ((1-k) u + k u^2) (planar:
                                     #   linear)
  lateral_wind_n: 0.0                # [N] (-inf, inf): constant force along +e
  gust:                        # lateral step gust along +e during [start_s, start_s + duration_s) of mission time
    force_n: 0.0                     # [N] (-inf, inf): the step's force along +e
    start_s: 2.0                     # [s] [0.0, inf): mission time of the step
    duration_s: 1.0                  # [s] [0.0, inf): how long it lasts
  initial_roll_rad: 0.0              # [rad] [-1.5, 1.5]: initial errors at mission start (held before it too)
  initial_yaw_error_rad: 0.0         # [rad] [-3.141592653589793, 3.141592653589793]: yaw - heading_rad
  initial_lateral_m: 0.0             # [m] (-inf, inf): offset from the plane along e
autopilot:
  profile: px4                       # px4 | ardupilot: the autopilot the vehicle presents itself as
