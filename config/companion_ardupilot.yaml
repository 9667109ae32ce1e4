# Companion configuration for ArduCopter >= 4.2 (SITL or hardware): README "Flying PX4 / ArduPilot SITL".
# The vehicle needs GUID_OPTIONS bit 3 (8) set. Check every value marked YOUR against your airframe.
# An override file: every key not given here is companion.yaml's.
base: companion.yaml
link:
  connect: "tcp:127.0.0.1:5760"      # a string: ArduPilot SITL serves TCP 5760; hardware: a serial device or UDP
rate_loop:
  tau_s: 0.05                        # [s] [0.0001, 1.0]: YOUR pitch-rate loop's time constant (a tuning value)
thrust_map:
  kind: hover                        # max_thrust | hover: normalised thrust from the hover thrust
  hover_thrust: 0.35                 # (0.0, 1.0): YOUR MOT_THST_HOVER (corrected in flight by estimate_hover)
  estimate_hover: true               # true | false: correct the scale in flight (hover_estimator)
autopilot:
  profile: ardupilot                 # auto | px4 | ardupilot: the HEARTBEAT must say ArduPilot
estimator:
  held_before_mission: false         # true | false: a real vehicle moves before our mission starts
