# ArduCopter SITL's built-in multicopter, --model quad (the + frame, quad_plus_motors), as the planar model of
# the companion's controller:
#   companion fly --airframe config/airframes/arducopter_quad.yaml ...
# Values from the ArduPilot tree (master of 2025-10-24, commit 2598e9d4b2e7); paths are relative to it. The
# controller's gains are per unit mass and inertia (config/controller.yaml), so they are rescaled for this
# airframe. Keys: those of config/controller.yaml's model section.
name: arducopter_quad
description: "ArduCopter SITL --model quad (+ frame): 3 kg, pitch inertia 0.023 kg m^2, 75 N"
model:
  # libraries/SITL/SIM_Frame.h:85  float mass = 3.0;
  mass_kg: 3.0
  # libraries/SITL/SIM_Frame.cpp:605 moment_of_inertia.x = mass * 0.25 * sq(diagonal_size * 0.5) (.y the same),
  # diagonal_size 0.35 m (SIM_Frame.h:88): 3 x 0.25 x 0.175^2 = 0.02297 kg m^2
  inertia_kg_m2: 0.023
  # SIM_Frame.cpp:583 velocity_max = hover_velocity_out / sqrtf(hoverThrOut), with thrust ~ velocity_out^2
  # (libraries/SITL/SIM_Motor.cpp:215-218): full thrust = m g / hoverThrOut, hoverThrOut 0.39 (SIM_Frame.h:108)
  # = 3 x 9.81 / 0.39 = 75.5 N in total (18.9 N per motor); 75.0 keeps a little below it
  max_thrust_n: 75.0
  # + frame: the front and back motors sit diagonal_size = 0.35 m from the centre on the pitch axis
  # (libraries/SITL/SIM_Motor.cpp:188, SIM_Frame.cpp:383 "quad" = quad_plus_motors); one at full thrust and the
  # other off: 0.35 m x 18.9 N = 6.6 N m
  max_moment_nm: 6.6
  gravity_m_s2: 9.81
# Not modelled by the planar controller: MOT_THST_HOVER 0.39 and MOT_THST_EXPO 0.65
# (Tools/autotest/default_params/copter.parm:70-71) shape the map from the normalised thrust to force.
