# Companion configuration for PX4 (SITL or hardware): docs/sitl-px4.md. Check every value marked YOUR against
# your airframe and its parameters. PX4 SIH quadx values are cited from the PX4 tree.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
link:
  connect: "udpin:127.0.0.1:14540"   # a string: pymavlink connection string; --connect overrides it
control:
  rate_hz: 100.0                     # [Hz] [10.0, 2000.0]: the control rate of companion fly: requested from the
                                     #   vehicle, checked against what it streams
rate_loop:                           # PX4's rate loop + SIH's 50 ms motor lag, fitted to recorded flights (docs/sitl-px4.md):
                                     # 32 ms dead time + 20 ms + 40 ms lags; 0.05 s rang at 2 Hz (pitch +-0.5 rad)
                                     # min_thrust_share: SIH's mixer makes the pitch moment from rotor thrust
                                     # differences, |M| <= 0.2 m min(F, 20 N - F) (sih.cpp:323): no thrust, no moment
                                     # to turn back (docs/sitl-px4.md, finding 5). max_rate_step_rad_s is not set:
                                     # with PX4's dead time modelled (latency_compensation) a bound only cost
                                     # authority (docs/sitl-px4.md, session 5)
  tau_s: 0.1                         # [s] [0.0001, 1.0]: the vehicle's pitch-rate loop time constant (M = J/tau (q_sp
                                     #   - q))
  min_thrust_share: 0.5              # [0.0, 1.0): rotors make the moment: the position level keeps F_c >= share |T|
                                     #   however far the vehicle is off theta_c (0: F_c = max(T.q, 0), the paper)
thrust_map:
  kind: hover                        # max_thrust | hover: max_thrust: scale = max_thrust_n; hover: scale = m g /
                                     #   c(hover_thrust)
  hover_thrust: 0.49                 # (0.0, 1.0): (kind hover) normalised thrust that holds hover (PX4 MPC_THR_HOVER)
  estimate_hover: true               # true | false: correct the scale in flight from the vertical acceleration
                                     #   (hover_estimator)
hover_estimator:                     # drag_n_per_m_s: SIH's linear drag, SIH_KDV 1 N/(m/s) (sih_params.c:215,
                                     # sih.cpp:325); without it a 2 m/s climb read as a low thrust scale (17 of 20 N)
                                     # that held the vehicle 0.3 m high for seconds (docs/sitl-px4.md, session 5)
  motor_tau_s: 0.05                  # [s] [0.0, 1.0]: the motors' first-order lag behind the command; the thrust
                                     #   flown is c(u) s filtered with it (0: none)
  drag_n_per_m_s: 1.0                # [N s/m] [0.0, 100.0]: the vehicle's linear drag D = -k v: its vertical impulse
                                     #   is added back before the scale is inferred (0: none)
autopilot:
  profile: px4                       # auto | px4 | ardupilot: detected from the HEARTBEAT (auto); a configured one
                                     #   must match
out_of_plane:                        # PX4's LOCAL_POSITION_NED velocity disagrees with its own position by up to
                                     # 0.4 m/s for seconds, and its roll estimate is a few 0.01 rad off: the rate from
                                     # positions and integral action remove the offsets the PD hold kept (docs/sitl-px4.md)
                                     # Gains for PX4's roll response (100 ms from rate setpoint to roll rate at 1 Hz,
                                     # positions 20 ms late): companion.yaml's 6.25 / 5 / 5 ring on it at 1 Hz (roll
                                     # +-0.3 rad, phase margin -9 deg); these are wn 1.25 rad/s, damping 0.7 (kp = wn^2,
                                     # kd = 2 0.7 wn, ki = 0.16 kp kd as before): phase margin 40 deg, gain margin 2.8
                                     # (docs/sitl-px4.md, session 6)
  lateral_kp_per_s2: 1.5625          # [1/s^2] [0.0, 100.0]: roll_des = -(kp * lateral + kd * lateral_rate) / g,
                                     #   clipped to max_roll_rad
  lateral_kd_per_s: 1.75             # [1/s] [0.0, 100.0]: kd above
  lateral_ki_per_s3: 0.44            # [1/s^3] [0.0, 100.0]: integral action: + ki * integral(lateral dt) inside
                                     #   roll_des; 0 = PD only; needs kd * kp > ki
  max_integral_roll_rad: 0.1         # [rad] [0.0, 0.5]: the integral term's share of roll_des is kept within this
                                     #   (anti-windup)
  lateral_rate_source: positions     # reported | positions: lateral_rate: the vehicle's reported velocity | a
                                     #   filtered difference of its positions
estimator:                           # LOCAL_POSITION_NED / ATTITUDE are PX4's own (smooth) estimates; the model misses
                                     # SIH's drag (1 N per m/s) and motor lag (50 ms): larger process noise
  position_sigma_m: 0.02             # [m] (0.0, 10.0]: position measurement noise, 1 sigma
  velocity_sigma_m_s: 0.05           # [m/s] (0.0, 10.0]: velocity measurement noise, 1 sigma
  angle_sigma_rad: 0.01              # [rad] (0.0, 1.0]: pitch measurement noise, 1 sigma
  angle_rate_sigma_rad_s: 0.05       # [rad/s] (0.0, 10.0]: pitch rate measurement noise, 1 sigma
  accel_noise_m_s2: 3.0              # [m/s^2/sqrt(Hz)] (0.0, 100.0]: sqrt spectral density of unmodelled acceleration
  angular_accel_noise_rad_s2: 30.0   # [rad/s^2/sqrt(Hz)] (0.0, 1000.0]: sqrt spectral density of unmodelled angular
                                     #   acceleration
  held_before_mission: false         # true | false: the vehicle's state is constant until OFFBOARD (bundled vehicle;
                                     #   a grounded real vehicle); false: predict kinematically before mission start
  max_position_lag_s: 0.03           # [s] [0.0, 0.1]: position samples up to this much older than the filter's time
                                     #   are shifted with the model and fused (0: dropped)
  accuracy_margin_sigma: 2.0         # [0.0, 5.0]: every barrier widened by this many sigma of the autopilot's own
                                     #   position accuracy (PX4 ESTIMATOR_STATUS; ArduPilot: EKF_STATUS_REPORT's
                                     #   innovation test ratios in metres, margin.py); 0 = off
latency_compensation:                # PX4's own dead time from setpoint to moment: 32 ms fitted from recorded flights
                                     # (the companion's setpoint against PX4's reported rate, docs/sitl-px4.md
                                     # finding 2); TIMESYNC measures only the link (~1 ms on loopback)
  autopilot_delay_s: 0.03            # [s] [0.0, 0.5]: the autopilot's own dead time from setpoint to moment, added to
                                     #   the measured round trip (0: none, the bundled vehicle)
