# The bundled software vehicle (sim-vehicle): airframe, rate loop, sensors, autopilot emulation, time.
# Every key is optional; the values below are the defaults. Units are in the key names.
vehicle:                     # the nominal airframe (the paper's values), as the autopilot is tuned for it
  mass_kg: 1.0               # (0, inf)
  inertia_kg_m2: 0.25        # (0, inf)
  thrust_max_n: 40.0         # (0, inf): F = thrust * thrust_max_n * mismatch.thrust_scale
  moment_max_nm: 20.0        # (0, inf): the rate loop's moment clip
  gravity_m_s2: 9.81         # (0, inf)
  rate_loop_tau_s: 0.02      # (0, 1]: M = clip((J/tau)(q_sp - q), +-moment_max_nm), J nominal
  dynamics: planar           # planar | 3d (6-DOF, see dynamics_3d and config/vehicle_3d.yaml)
plane:                       # where the scenario's plane lies in NED (both dynamics; planar ignores offset_m)
  heading_rad: 0.0           # [-pi, pi]: the plane's +x is u = (cos h, sin h) in (north, east)
  offset_m: 0.0              # the plane's offset along e = (-sin h, cos h) (right of u)
dynamics_3d:                 # read in 3d only
  roll_inertia_kg_m2: 0.25   # (0, inf): body x (pitch: vehicle.inertia_kg_m2, body y)
  yaw_inertia_kg_m2: 0.45    # (0, inf): body z
  roll_rate_tau_s: 0.02      # (0, 1]: roll rate loop (pitch: vehicle.rate_loop_tau_s)
  yaw_rate_tau_s: 0.05       # (0, 1]
  roll_moment_max_nm: 20.0   # (0, inf)
  yaw_moment_max_nm: 5.0     # (0, inf)
  thrust_curve_factor: 0.3   # [0, 1]: F = thrust_max_n * thrust_scale * ((1-k) u + k u^2) (planar: linear)
  lateral_wind_n: 0.0        # constant force along +e (N)
  gust:                      # lateral step gust along +e during [start_s, start_s + duration_s) of mission time
    force_n: 0.0
    start_s: 2.0             # [0, inf)
    duration_s: 1.0          # [0, inf)
  initial_roll_rad: 0.0      # [-1.5, 1.5]: initial errors at mission start (held before it too)
  initial_yaw_error_rad: 0.0 # [-pi, pi]: yaw - heading_rad
  initial_lateral_m: 0.0     # offset from the plane along e
mismatch:                    # the true plant relative to the nominal airframe (1 = no mismatch)
  mass_scale: 1.0            # [0.1, 10]
  inertia_scale: 1.0         # [0.1, 10]
  thrust_scale: 1.0          # [0.1, 10]
actuator:
  delay_s: 0.0               # [0, 1]: setpoints take effect this long after the period they answer
wind:
  force_n: [0.0, 0.0]        # constant force in the paper's plane (x north, y up)
  gust_std_n: 0.0            # [0, inf): stationary std of an Ornstein-Uhlenbeck gust force per axis
  gust_tau_s: 1.0            # (0, inf): gust correlation time
ground:
  impact_speed_m_s: 2.0      # [1.5 * autopilot.land_speed_m_s, inf): touching the ground faster than this
                             # counts as a collision (room above LAND's touchdown, which is not one)
timing:
  control_rate_hz: 250.0     # (0, 1000]: one telemetry period; the lockstep step
  physics_rate_hz: 1000.0    # RK4 grid; an integer multiple of control_rate_hz, <= 100000
  lockstep_timeout_s: 0.2    # (0, 10]: wall-clock wait for the answering setpoint in lockstep
  lockstep_spin_s: 0.001     # [0, 0.01]: busy-poll this long before blocking (a blocked wake-up costs ~80 us)
sensors:
  position_rate_hz: 250.0    # LOCAL_POSITION_NED; control_rate_hz / rate must be an integer
  attitude_rate_hz: 250.0    # ATTITUDE and ATTITUDE_QUATERNION; same rule
  noise:                     # 1 sigma, Gaussian, seeded
    position_m: 0.01
    velocity_m_s: 0.02
    angle_rad: 0.005
    angular_rate_rad_s: 0.02
  bias:                      # constant, in the paper's frame
    position_m: [0.0, 0.0]
    velocity_m_s: [0.0, 0.0]
    angle_rad: 0.0
    angular_rate_rad_s: 0.0
autopilot:
  offboard_loss_timeout_s: 0.5   # (0, 60]: PX4 COM_OF_LOSS_T (vehicle time)
  failsafe_hold_s: 3.0           # [0, 600]: after offboard loss: hold this long, then land
  max_body_rate_rad_s: 30.0      # (0, inf): larger setpoint rates are refused and counted
  land_speed_m_s: 1.0            # (0, 10]: AUTO.LAND descent rate
  disarm_after_land_s: 2.0       # [0, 60]: auto-disarm this long after touchdown (PX4 COM_DISARM_LAND)
  hold_kp_per_s2: 4.0            # (0, inf): hold/land position gain (acceleration per metre)
  hold_kd_per_s: 4.0             # (0, inf): hold/land velocity gain
  attitude_gain_per_s: 10.0      # (0, inf): hold/land attitude loop (rate per radian)
  max_tilt_rad: 0.6              # (0, 1.5]: hold/land tilt limit
  profile: px4                   # px4 | ardupilot: the autopilot the vehicle presents itself as
  ardupilot_guid_options: 8      # [0, 2^24] integer: GUID_OPTIONS (bit 3 = 8: thrust is thrust, else a climb rate)
  ardupilot_guid_timeout_s: 3.0  # (0, 60]: GUID_TIMEOUT: GUIDED levels after this long without a setpoint
security:                        # MAVLink 2 message signing (mavlink.md "Security"); off without a key file
  signing_key_file: null         # file with the 32-byte secret as 64 hex characters (whitespace around it is
                                 # ignored; the companion's link.signing.key_file format); a relative path is
                                 # taken from this file's folder; null: sign nothing, check nothing
  require_signing: null          # true | false | null (= true when a key file is given): refuse and count
                                 # unsigned frames; badly signed and replayed ones are refused either way
  link_id: 0                     # [0, 255]: the link id in the vehicle's signatures
