# Companion configuration for ArduCopter >= 4.2 (SITL or hardware): docs/sitl-ardupilot.md.
# The vehicle needs GUID_OPTIONS bit 3 (8) set. Check every value marked YOUR against your airframe.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
link:
  connect: "tcp:127.0.0.1:5760"      # a string: pymavlink connection string; --connect overrides it
rate_loop:
  tau_s: 0.05                        # [s] [0.0001, 1.0]: the vehicle's pitch-rate loop time constant (M = J/tau (q_sp
                                     #   - q))
thrust_map:
  kind: hover                        # max_thrust | hover: max_thrust: scale = max_thrust_n; hover: scale = m g /
                                     #   c(hover_thrust)
  hover_thrust: 0.39                 # (0.0, 1.0): (kind hover) normalised thrust that holds hover (PX4 MPC_THR_HOVER)
  curve_factor: 0.0                  # [0.0, 1.0]: k above (PX4 THR_MDL_FAC); 0: linear
  estimate_hover: true               # true | false: correct the scale in flight from the vertical acceleration
                                     #   (hover_estimator)
autopilot:
  profile: ardupilot                 # auto | px4 | ardupilot: detected from the HEARTBEAT (auto); a configured one
                                     #   must match
estimator:
  held_before_mission: false         # true | false: the vehicle's state is constant until OFFBOARD (bundled vehicle;
                                     #   a grounded real vehicle); false: predict kinematically before mission start
