# Companion process configuration (companion fly). Every key is validated; unknown keys are errors.
link:
  connect: "udpin:127.0.0.1:14540"   # a string: pymavlink connection string; --connect overrides it
  source_system: 1                   # [1, 255]: our MAVLink system id (the companion shares the vehicle's)
  source_component: 191              # [1, 255]: our component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)
  target_system: 1                   # [1, 255]: telemetry is accepted only from this system ...
  target_component: 1                # [1, 255]: ... and component
  heartbeat_rate_hz: 1.0             # [Hz] [0.2, 10.0]: our HEARTBEAT rate
  spin_s: 0.0                        # [s] [0.0, 0.1]: busy-poll the socket this long before sleeping (0: never spin)
  signing:                           # MAVLink 2 signing, off by default; give the vehicle the same key file (security.signing_key_file)
    key_file: null                   # a file path | null: MAVLink 2 signing: a file with the 32-byte secret as 64 hex
                                     #   characters, relative to this file's folder (give the vehicle the same file:
                                     #   security.signing_key_file); null: no signing
    link_id: 0                       # [0, 255]: the link id in our signatures
    require: true                    # true | false: with a key: refuse unsigned / badly signed / replayed frames
control:
  rate_hz: 250.0                     # [Hz] [10.0, 2000.0]: the control rate of companion fly: requested from the
                                     #   vehicle, checked against what it streams
rate_loop:
  tau_s: 0.02                        # [s] [0.0001, 1.0]: the vehicle's pitch-rate loop time constant (M = J/tau (q_sp
                                     #   - q))
  max_rate_step_rad_s: null          # [rad/s] (0.0, 100.0] | null: |q_sp - q| is kept within this, and the QP's M_max
                                     #   within the moment of that step (null: no bound)
  min_thrust_share: 0.0              # [0.0, 1.0): rotors make the moment: the position level keeps F_c >= share |T|
                                     #   however far the vehicle is off theta_c (0: F_c = max(T.q, 0), the paper)
thrust_map:                          # F = scale * c(u), c(u) = (1 - k) u + k u^2, u the normalised thrust sent
  kind: max_thrust                   # max_thrust | hover: max_thrust: scale = max_thrust_n; hover: scale = m g /
                                     #   c(hover_thrust)
  max_thrust_n: 40.0                 # [N] (0.0, inf): (kind max_thrust) F = u * max_thrust_n
  hover_thrust: 0.5                  # (0.0, 1.0): (kind hover) normalised thrust that holds hover (PX4 MPC_THR_HOVER)
  curve_factor: 0.0                  # [0.0, 1.0]: k above (PX4 THR_MDL_FAC); 0: linear
  estimate_hover: false              # true | false: correct the scale in flight from the vertical acceleration
                                     #   (hover_estimator)
hover_estimator:                     # optional section; a scalar Kalman filter on the thrust scale
  window_s: 0.1                      # [s] [0.01, 2.0]: vertical velocity change measured over this much vehicle time
  initial_sigma_fraction: 0.3        # (0.0, 1.0]: 1-sigma prior, as a fraction of the configured scale
  process_noise_fraction_per_sqrt_s: 0.01  # [1/sqrt(s)] [0.0, 1.0]: random walk of the scale (battery sag)
  accel_noise_m_s2: 0.5              # [m/s^2] (0.0, 100.0]: unmodelled vertical acceleration (drag, gusts), 1 sigma
  gate_chi2: 10.8                    # [1.0, inf): windows whose innovation exceeds this (1 dof, p ~ 1e-3) are
                                     #   rejected
  motor_tau_s: 0.0                   # [s] [0.0, 1.0]: the motors' first-order lag behind the command; the thrust
                                     #   flown is c(u) s filtered with it (0: none)
  drag_n_per_m_s: 0.0                # [N s/m] [0.0, 100.0]: the vehicle's linear drag D = -k v: its vertical impulse
                                     #   is added back before the scale is inferred (0: none)
autopilot:                           # optional section
  profile: auto                      # auto | px4 | ardupilot: detected from the HEARTBEAT (auto); a configured one
                                     #   must match
  ardupilot:
    guided_mode: GUIDED              # GUIDED | GUIDED_NOGPS: the mode our attitude targets are flown in
    hold_mode: LOITER                # LOITER | BRAKE: the hold of the end action and of every safe stop
    require_thrust_option: true      # true | false: read GUID_OPTIONS at start-up; refuse to fly unless bit 3 (8) is
                                     #   set
    max_guid_timeout_s: 0.5          # [s] [0.1, 5.0]: GUID_TIMEOUT is read at start-up: GUIDED flies our last body
                                     #   rates that long when setpoints stop; longer (or not answered) is set to
                                     #   set_guid_timeout_s, or refused (exit 5)
    set_guid_timeout_s: 0.3          # [s] [0.0, 5.0]: what a too long GUID_TIMEOUT is set to (PARAM_SET, confirmed by
                                     #   PARAM_VALUE; ArduPilot stores it); 0: never set it, refuse instead
    abort_brake_s: 3.0               # [s] [0.0, 30.0]: every hand-over from GUIDED (end action hold, stop, abort):
                                     #   BRAKE first, then the hold mode once the vehicle is at rest (in-plane speed <
                                     #   0.3 m/s) or after this long (0: the hold mode at once)
latency_compensation:                # optional section: act on the state the setpoint will meet (Smith predictor)
  enabled: true                      # true | false: act on the state the setpoint will meet (Smith predictor); the
                                     #   round trip D is measured with TIMESYNC in vehicle time (0 in lockstep)
  max_delay_s: 0.1                   # [s] [0.0, 1.0]: D is capped here; the state is predicted D ahead with the
                                     #   inputs in flight
  timesync_rate_hz: 5.0              # [Hz] [0.1, 100.0]: TIMESYNC requests sent beside setpoints
  window: 9                          # [1, 1000]: D is the median of this many recent round trips
  autopilot_delay_s: 0.0             # [s] [0.0, 0.5]: the autopilot's own dead time from setpoint to moment, added to
                                     #   the measured round trip (0: none, the bundled vehicle)
plane:                               # optional section: where the paper's plane lies in NED
  heading_rad: 0.0                   # [rad] [-3.141592653589793, 3.141592653589793]: the plane's +x axis is (cos h,
                                     #   sin h) in (north, east)
  offset_m: 0.0                      # [m] [-10000.0, 10000.0]: the plane's offset along (-sin h, cos h)
out_of_plane:                        # optional section: roll, yaw and lateral hold for a 3D vehicle (zero on a planar one)
  enabled: true                      # true | false: roll, yaw and lateral hold for a 3D vehicle (zero on a planar
                                     #   one)
  lateral_kp_per_s2: 6.25            # [1/s^2] [0.0, 100.0]: roll_des = -(kp * lateral + kd * lateral_rate) / g,
                                     #   clipped to max_roll_rad
  lateral_kd_per_s: 5.0              # [1/s] [0.0, 100.0]: kd above
  max_roll_rad: 0.3                  # [rad] (0.0, 1.0]: the roll wanted is clipped to this
  roll_gain_per_s: 8.0               # [1/s] (0.0, 100.0]: roll rate = gain * (roll_des - roll)
  yaw_gain_per_s: 3.0                # [1/s] (0.0, 100.0]: yaw rate = -gain * (yaw - heading)
  max_rate_rad_s: 3.0                # [rad/s] (0.0, 30.0]: roll and yaw rate setpoints clipped to this
  max_tilt_compensation: 1.2         # [1.0, 2.0]: thrust scaled by 1 / sqrt(1 - t_lateral^2), at most this
  lateral_ki_per_s3: 0.0             # [1/s^3] [0.0, 100.0]: integral action: + ki * integral(lateral dt) inside
                                     #   roll_des; 0 = PD only; needs kd * kp > ki
  max_integral_roll_rad: 0.0         # [rad] [0.0, 0.5]: the integral term's share of roll_des is kept within this
                                     #   (anti-windup)
  lateral_rate_source: reported      # reported | positions: lateral_rate: the vehicle's reported velocity | a
                                     #   filtered difference of its positions
  lateral_rate_filter_tau_s: 0.1     # [s] [0.0, 2.0]: (positions) low-pass of the position difference
estimator:                           # tuned for the bundled vehicle's default sensor noise (1 sigma)
  position_sigma_m: 0.01             # [m] (0.0, 10.0]: position measurement noise, 1 sigma
  velocity_sigma_m_s: 0.02           # [m/s] (0.0, 10.0]: velocity measurement noise, 1 sigma
  angle_sigma_rad: 0.005             # [rad] (0.0, 1.0]: pitch measurement noise, 1 sigma
  angle_rate_sigma_rad_s: 0.02       # [rad/s] (0.0, 10.0]: pitch rate measurement noise, 1 sigma
  accel_noise_m_s2: 0.5              # [m/s^2/sqrt(Hz)] (0.0, 100.0]: sqrt spectral density of unmodelled acceleration
  angular_accel_noise_rad_s2: 5.0    # [rad/s^2/sqrt(Hz)] (0.0, 1000.0]: sqrt spectral density of unmodelled angular
                                     #   acceleration
  gate_chi2_position: 23.5           # [1.0, inf): Mahalanobis gate, 4 dof (p ~ 1e-4)
  gate_chi2_attitude: 18.4           # [1.0, inf): Mahalanobis gate, 2 dof (p ~ 1e-4)
  held_before_mission: true          # true | false: the vehicle's state is constant until OFFBOARD (bundled vehicle;
                                     #   a grounded real vehicle); false: predict kinematically before mission start
  max_position_lag_s: 0.0            # [s] [0.0, 0.1]: position samples up to this much older than the filter's time
                                     #   are shifted with the model and fused (0: dropped)
  accuracy_margin_sigma: 0.0         # [0.0, 5.0]: every barrier widened by this many sigma of the autopilot's own
                                     #   position accuracy (PX4 ESTIMATOR_STATUS; ArduPilot: EKF_STATUS_REPORT's
                                     #   innovation test ratios in metres, margin.py); 0 = off
obstacle_tracker:
  position_sigma_m: 0.01             # [m] (0.0, 10.0]: obstacle position measurement noise, 1 sigma
  velocity_sigma_m_s: 0.02           # [m/s] (0.0, 10.0]: obstacle velocity measurement noise, 1 sigma
  jerk_noise_m_s3: 0.5               # [m/s^3/sqrt(Hz)] (0.0, 1000.0]: sqrt spectral density of the obstacle's jerk
  stale_after_s: 0.5                 # [s] (0.0, 10.0]: vehicle time without a sample: the track is stale (an error)
  gate_chi2: 23.5                    # [1.0, inf): Mahalanobis gate of an obstacle sample
  reacquire_after_gated: 3           # [1, 1000]: this many gated samples in a row: re-initialise the track from the
                                     #   latest
session:
  heartbeat_timeout_s: 10.0          # [s] (0.0, 600.0]: wait this long (wall) for the vehicle's first heartbeat
  command_timeout_s: 2.0             # [s] (0.0, 60.0]: per attempt: ACK and the HEARTBEAT confirming the change
  command_attempts: 3                # [1, 10]: attempts per command
  telemetry_timeout_s: 5.0           # [s] (0.0, 600.0]: wall time to receive the streams at start-up
  rate_check_s: 0.5                  # [s] (0.0, 60.0]: vehicle time over which the received rates are measured
  min_rate_fraction: 0.8             # (0.0, 1.0]: of the requested rate
  stream_before_offboard_s: 1.0      # [s] [1.0, 60.0]: vehicle time of setpoint streaming before asking for OFFBOARD
  end_action: hold                   # hold | land | hover | park: hover: keep flying the CBF controller at the
                                     #   reference's final point for hover_s, then hold. park: fly (CBF on) for hover_s
                                     #   to the point farthest from every obstacle and every position a moving obstacle
                                     #   was seen at, then hold there (the autopilot's hold knows no obstacle)
  land_timeout_s: 30.0               # [s] (0.0, 600.0]: give up waiting for the landing after this
  hover_s: 10.0                      # [s] (0.0, 3600.0]: vehicle time of the hover or park end action
  retry_rejected_s: 5.0              # [s] [0.0, 600.0]: a command answered TEMPORARILY_REJECTED is retried with back-
                                     #   off this long
watchdog:
  telemetry_stale_s: 0.5             # [s] (0.0, 60.0]: wall time without ATTITUDE or LOCAL_POSITION_NED in flight
                                     #   (more than one control period)
  heartbeat_lost_s: 10.0             # [s] (0.0, 60.0]: wall time without a vehicle heartbeat (1 Hz); 3 s aborted a
                                     #   (c) flight at 20 % datagram loss
  max_consecutive_infeasible: 10     # [1, 100000]: infeasible or fallback steps in a row
  max_consecutive_gated: 50          # [1, 100000]: samples of one kind (position or attitude) rejected in a row by
                                     #   the gate
  max_position_sigma_m: 0.5          # [m] (0.0, 100.0]: estimator divergence bound (1 sigma)
  max_angle_sigma_rad: 0.3           # [rad] (0.0, 10.0]: estimator divergence bound (1 sigma)
  late_step_fraction: 1.0            # (0.0, 100.0]: a step is late when its latency exceeds this fraction of the
                                     #   period
  brake_before_hold_s: 1.5           # [s] [0.0, 10.0]: on giving up (repeated infeasibility) with a sound estimate:
                                     #   stop where we are with the barrier on, at most this long, then hold; 0: hold at
                                     #   once
realtime:                            # optional section: the control loop's scheduling (docs/realtime.md)
  priority: 0                        # [0, 99]: SCHED_FIFO priority (--rt-priority); 0: normal scheduling
  cpu: null                          # [0, 4095] | null: pin the loop to this CPU (< the machine's CPU count); null:
                                     #   any
  lock_memory: false                 # true | false: mlockall; if the OS refuses any of these, one line says so and
                                     #   the flight goes on
