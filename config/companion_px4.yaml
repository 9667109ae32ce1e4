# Companion configuration for PX4 (SITL or hardware): README "Flying PX4 / ArduPilot SITL". Check every value
# marked YOUR against your airframe and its parameters.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
link:
  connect: "udpin:127.0.0.1:14540"   # a string: PX4 SITL's onboard link sends here; hardware: a serial device or UDP
rate_loop:
  tau_s: 0.05                        # [s] [0.0001, 1.0]: YOUR pitch-rate loop's time constant (a tuning value on PX4)
thrust_map:
  kind: hover                        # max_thrust | hover: normalised thrust from the hover thrust
  hover_thrust: 0.5                  # (0.0, 1.0): YOUR MPC_THR_HOVER (corrected in flight by estimate_hover)
  estimate_hover: true               # true | false: correct the scale in flight (hover_estimator)
autopilot:
  profile: px4                       # auto | px4 | ardupilot: the HEARTBEAT must say PX4
estimator:
  held_before_mission: false         # true | false: a real vehicle moves before our mission starts
