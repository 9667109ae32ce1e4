# Companion configuration for ArduCopter >= 4.2 (SITL or hardware): README "Flying PX4 / ArduPilot SITL".
# The vehicle needs GUID_OPTIONS bit 3 (8) set. Check every value marked YOUR against your airframe.
# Companion process configuration (companion fly). Every key is validated; unknown keys are errors.
link:
  connect: "tcp:127.0.0.1:5760"     # ArduPilot SITL serves TCP 5760; hardware: a serial device or UDP
  source_system: 1                   # the companion shares the vehicle's system id ...
  source_component: 191              # ... as MAV_COMP_ID_ONBOARD_COMPUTER
  target_system: 1                   # telemetry is accepted only from this system ...
  target_component: 1                # ... and component
  heartbeat_rate_hz: 1.0
  spin_s: 0.0                        # busy-poll the socket this long before sleeping (0: never spin)
  signing:                           # MAVLink 2 signing, off by default; give the vehicle the same key file (security.signing_key_file)
    key_file: null                   # a file with the 32-byte secret key as 64 hex characters; null: no signing
    link_id: 0
    require: true                    # with a key: refuse unsigned / badly signed / replayed frames
control:
  rate_hz: 250.0                     # telemetry / control rate requested (SET_MESSAGE_INTERVAL); SITL delivers it: docs/sitl-ardupilot.md
rate_loop:
  tau_s: 0.05                        # YOUR pitch-rate loop's time constant (a tuning value)
thrust_map:                          # F = scale * c(u), c(u) = (1 - k) u + k u^2, u the normalised thrust sent
  kind: hover                      # normalised thrust from the hover thrust
  max_thrust_n: 40.0                 # (kind max_thrust) the bundled vehicle: F = thrust * F_max
  hover_thrust: 0.39                 # YOUR MOT_THST_HOVER (SITL copter.parm: 0.39; checked against the vehicle's at start-up,
                                     # corrected in flight by estimate_hover)
  curve_factor: 0.0                  # 0: ArduPilot's mixer linearises with MOT_THST_EXPO (checked at start-up)
  estimate_hover: true
hover_estimator:                     # optional section; a scalar Kalman filter on the thrust scale
  window_s: 0.1                      # [0.01, 2]: vertical velocity change measured over this much vehicle time
  initial_sigma_fraction: 0.3        # (0, 1]: 1-sigma prior, as a fraction of the configured scale
  process_noise_fraction_per_sqrt_s: 0.01  # [0, 1]: random walk of the scale (battery sag)
  accel_noise_m_s2: 0.5              # (0, 100]: unmodelled vertical acceleration (drag, gusts), 1 sigma
  gate_chi2: 10.8                    # windows whose innovation exceeds this (1 dof, p ~ 1e-3) are rejected
autopilot:                           # optional section
  profile: ardupilot
  ardupilot:
    guided_mode: GUIDED              # GUIDED | GUIDED_NOGPS: the mode our attitude targets are flown in
    hold_mode: LOITER                # LOITER | BRAKE: the hold of the end action and of every safe stop
    require_thrust_option: true      # read GUID_OPTIONS at start-up; refuse to fly unless bit 3 (8) is set
latency_compensation:                # optional section: act on the state the setpoint will meet (Smith predictor)
  enabled: true                      # the round trip D is measured with TIMESYNC in vehicle time (0 in lockstep)
  max_delay_s: 0.1                   # [0, 1]: D is capped here; the state is predicted D ahead with the inputs in flight
  timesync_rate_hz: 5.0              # [0.1, 100]: TIMESYNC requests sent beside setpoints
  window: 9                          # D is the median of this many recent round trips
plane:                               # optional section: where the paper's plane lies in NED
  heading_rad: 0.0                   # [-pi, pi]: the plane's +x axis is (cos h, sin h) in (north, east)
  offset_m: 0.0                      # the plane's offset along (-sin h, cos h)
out_of_plane:                        # optional section: roll, yaw and lateral hold for a 3D vehicle (zero on a planar one)
  enabled: true
  lateral_kp_per_s2: 6.25            # roll_des = -(kp * lateral + kd * lateral_rate) / g, clipped to max_roll_rad
  lateral_kd_per_s: 5.0
  max_roll_rad: 0.3
  roll_gain_per_s: 8.0               # roll rate = gain * (roll_des - roll)
  yaw_gain_per_s: 3.0                # yaw rate = -gain * (yaw - heading)
  max_rate_rad_s: 3.0                # roll and yaw rate setpoints clipped to this
  max_tilt_compensation: 1.2         # [1, 2]: thrust scaled by 1 / sqrt(1 - t_lateral^2), at most this
estimator:                           # tuned for the bundled vehicle's default sensor noise (1 sigma)
  position_sigma_m: 0.01
  velocity_sigma_m_s: 0.02
  angle_sigma_rad: 0.005
  angle_rate_sigma_rad_s: 0.02
  accel_noise_m_s2: 0.5              # sqrt spectral density of unmodelled acceleration
  angular_accel_noise_rad_s2: 5.0    # sqrt spectral density of unmodelled angular acceleration
  gate_chi2_position: 23.5           # Mahalanobis gate, 4 dof (p ~ 1e-4)
  gate_chi2_attitude: 18.4           # Mahalanobis gate, 2 dof (p ~ 1e-4)
  held_before_mission: false        # a real vehicle moves before our mission starts
                                     # real vehicle); false: predict kinematically before mission start
obstacle_tracker:
  position_sigma_m: 0.01
  velocity_sigma_m_s: 0.02
  jerk_noise_m_s3: 0.5
  stale_after_s: 0.5                 # vehicle time without a sample: the track is stale (an error)
  gate_chi2: 23.5
  reacquire_after_gated: 3           # this many gated samples in a row: re-initialise the track from the latest
session:
  heartbeat_timeout_s: 10.0          # wait this long (wall) for the vehicle's first heartbeat
  command_timeout_s: 2.0             # per attempt: ACK and the HEARTBEAT confirming the change
  command_attempts: 3
  telemetry_timeout_s: 5.0           # wall time to receive the streams at start-up
  rate_check_s: 0.5                  # vehicle time over which the received rates are measured
  min_rate_fraction: 0.8             # of the requested rate
  stream_before_offboard_s: 1.0      # vehicle time of setpoint streaming before asking for OFFBOARD (>= 1)
  end_action: hold                   # hold | land | hover | park. hover: keep flying the CBF controller at the
                                     # reference's final point for hover_s, then hold. park: fly (CBF on) for hover_s
                                     # to the point farthest from every obstacle and every position a moving obstacle
                                     # was seen at, then hold there (the autopilot's hold knows no obstacle)
  land_timeout_s: 30.0
  hover_s: 10.0                      # (0, 3600]: vehicle time of the hover or park end action
watchdog:
  telemetry_stale_s: 0.5             # wall time without ATTITUDE or LOCAL_POSITION_NED in flight
  heartbeat_lost_s: 10.0             # wall time without a vehicle heartbeat (1 Hz): a dead vehicle shows first as stale
                                     # telemetry; 3 s aborted a (c) flight at 20 % datagram loss (3 heartbeats lost in a row)
  max_consecutive_infeasible: 10     # infeasible or fallback steps in a row
  max_consecutive_gated: 50          # measurements rejected in a row by the gate
  max_position_sigma_m: 0.5          # estimator divergence bounds (1 sigma)
  max_angle_sigma_rad: 0.3
  late_step_fraction: 1.0            # a step is late when its latency exceeds this fraction of the period
