# The bundled software vehicle (sim-vehicle): airframe, rate loop, sensors, autopilot emulation, time.
# Every key is optional; the values below are the defaults. Units are in the key names.
vehicle:                     # the nominal airframe (the paper's values), as the autopilot is tuned for it
  mass_kg: 1.0                       # [kg] (0.0, inf): nominal mass
  inertia_kg_m2: 0.25                # [kg m^2] (0.0, inf): nominal pitch inertia (body y)
  thrust_max_n: 40.0                 # [N] (0.0, inf): F = thrust * thrust_max_n * mismatch.thrust_scale
  moment_max_nm: 20.0                # [N m] (0.0, inf): the rate loop's moment clip
  gravity_m_s2: 9.81                 # [m/s^2] (0.0, inf): gravity
  rate_loop_tau_s: 0.02              # [s] (0.0, 1.0]: M = clip((J/tau)(q_sp - q), +-moment_max_nm), J nominal
  dynamics: planar                   # planar | 3d: 3d: a 6-DOF rigid body (dynamics_3d, config/vehicle_3d.yaml)
plane:                       # where the scenario's plane lies in NED (both dynamics; planar ignores offset_m)
  heading_rad: 0.0                   # [rad] [-3.141592653589793, 3.141592653589793]: the plane's +x is u = (cos h,
                                     #   sin h) in (north, east)
  offset_m: 0.0                      # [m] (-inf, inf): the plane's offset along e = (-sin h, cos h) (right of u)
dynamics_3d:                 # read in 3d only
  roll_inertia_kg_m2: 0.25           # [kg m^2] (0.0, inf): body x (pitch: vehicle.inertia_kg_m2, body y)
  yaw_inertia_kg_m2: 0.45            # [kg m^2] (0.0, inf): body z
  roll_rate_tau_s: 0.02              # [s] (0.0, 1.0]: roll rate loop (pitch: vehicle.rate_loop_tau_s)
  yaw_rate_tau_s: 0.05               # [s] (0.0, 1.0]: yaw rate loop
  roll_moment_max_nm: 20.0           # [N m] (0.0, inf): roll moment clip
  yaw_moment_max_nm: 5.0             # [N m] (0.0, inf): yaw moment clip
  thrust_curve_factor: 0.3           # [0.0, 1.0]: F = thrust_max_n * thrust_scale * ((1-k) u + k u^2) (planar:
                                     #   linear)
  lateral_wind_n: 0.0                # [N] (-inf, inf): constant force along +e
  gust:                      # lateral step gust along +e during [start_s, start_s + duration_s) of mission time
    force_n: 0.0                     # [N] (-inf, inf): the step's force along +e
    start_s: 2.0                     # [s] [0.0, inf): mission time of the step
    duration_s: 1.0                  # [s] [0.0, inf): how long it lasts
  initial_roll_rad: 0.0              # [rad] [-1.5, 1.5]: initial errors at mission start (held before it too)
  initial_yaw_error_rad: 0.0         # [rad] [-3.141592653589793, 3.141592653589793]: yaw - heading_rad
  initial_lateral_m: 0.0             # [m] (-inf, inf): offset from the plane along e
mismatch:                    # the true plant relative to the nominal airframe (1 = no mismatch)
  mass_scale: 1.0                    # [0.1, 10.0]: true mass / nominal
  inertia_scale: 1.0                 # [0.1, 10.0]: true inertia / nominal
  thrust_scale: 1.0                  # [0.1, 10.0]: true thrust / nominal
actuator:
  delay_s: 0.0                       # [s] [0.0, 1.0]: setpoints take effect this long after the period they answer
wind:
  force_n: [0.0, 0.0]                # [N] 2 numbers, each in (-inf, inf): constant force in the paper's plane (x
                                     #   north, y up)
  gust_std_n: 0.0                    # [N] [0.0, inf): stationary std of an Ornstein-Uhlenbeck gust force per axis
  gust_tau_s: 1.0                    # [s] (0.0, inf): gust correlation time
ground:
  impact_speed_m_s: 2.0              # [m/s] (0.0, inf): touching the ground faster than this counts as a collision;
                                     #   at least 1.5 x autopilot.land_speed_m_s (a LAND touchdown is not one)
timing:
  control_rate_hz: 250.0             # [Hz] (0.0, 1000.0]: one telemetry period; the lockstep step
  physics_rate_hz: 1000.0            # [Hz] (0.0, 100000.0]: RK4 grid; an integer multiple of control_rate_hz
  lockstep_timeout_s: 0.2            # [s] (0.0, 10.0]: wall-clock wait for the answering setpoint in lockstep
  lockstep_spin_s: 0.001             # [s] [0.0, 0.01]: busy-poll this long before blocking (a blocked wake-up costs
                                     #   ~80 us)
sensors:
  position_rate_hz: 250.0            # [Hz] (0.0, 1000.0]: LOCAL_POSITION_NED; timing.control_rate_hz / rate must be
                                     #   an integer (absent: the control rate)
  attitude_rate_hz: 250.0            # [Hz] (0.0, 1000.0]: ATTITUDE and ATTITUDE_QUATERNION; same rule
  noise:                     # 1 sigma, Gaussian, seeded
    position_m: 0.01                 # [m] [0.0, inf): 1 sigma, Gaussian, seeded
    velocity_m_s: 0.02               # [m/s] [0.0, inf): 1 sigma
    angle_rad: 0.005                 # [rad] [0.0, inf): 1 sigma
    angular_rate_rad_s: 0.02         # [rad/s] [0.0, inf): 1 sigma
  bias:                      # constant, in the paper's frame
    position_m: [0.0, 0.0]           # [m] 2 numbers, each in (-inf, inf): constant, in the paper's frame
    velocity_m_s: [0.0, 0.0]         # [m/s] 2 numbers, each in (-inf, inf): constant
    angle_rad: 0.0                   # [rad] (-inf, inf): constant
    angular_rate_rad_s: 0.0          # [rad/s] (-inf, inf): constant
autopilot:
  offboard_loss_timeout_s: 0.5       # [s] (0.0, 60.0]: PX4 COM_OF_LOSS_T (vehicle time)
  failsafe_hold_s: 3.0               # [s] [0.0, 600.0]: after offboard loss: hold this long, then land
  max_body_rate_rad_s: 30.0          # [rad/s] (0.0, inf): larger setpoint rates are refused and counted
  land_speed_m_s: 1.0                # [m/s] (0.0, 10.0]: AUTO.LAND descent rate
  disarm_after_land_s: 2.0           # [s] [0.0, 60.0]: auto-disarm this long after touchdown (PX4 COM_DISARM_LAND)
  hold_kp_per_s2: 4.0                # [1/s^2] (0.0, inf): hold/land position gain (acceleration per metre)
  hold_kd_per_s: 4.0                 # [1/s] (0.0, inf): hold/land velocity gain
  attitude_gain_per_s: 10.0          # [1/s] (0.0, inf): hold/land attitude loop (rate per radian)
  max_tilt_rad: 0.6                  # [rad] (0.0, 1.5]: hold/land tilt limit
  profile: px4                       # px4 | ardupilot: the autopilot the vehicle presents itself as
  ardupilot_guid_options: 8          # [0, 16777216]: GUID_OPTIONS (bit 3 = 8: SET_ATTITUDE_TARGET thrust is thrust,
                                     #   else a climb rate); settable over PARAM_SET
  ardupilot_guid_timeout_s: 3.0      # [s] (0.0, 60.0]: GUID_TIMEOUT: GUIDED levels after this long without a setpoint
security:                        # MAVLink 2 message signing (mavlink.md "Security"); off without a key file
  signing_key_file: null             # a file path | null: file with the 32-byte secret as 64 hex characters
                                     #   (whitespace around it is ignored; the companion's link.signing.key_file
                                     #   format), relative to this file's folder; null: sign nothing, check nothing
  require_signing: null              # true | false | null: null = true when a key file is given: refuse and count
                                     #   unsigned frames; badly signed and replayed ones are refused either way
  link_id: 0                         # [0, 255]: the link id in the vehicle's signatures
