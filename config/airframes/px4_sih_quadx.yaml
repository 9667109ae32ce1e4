# PX4's built-in simulator (SIH), airframe sihsim_quadx, as the planar model of the companion's controller:
#   companion fly --airframe config/airframes/px4_sih_quadx.yaml ...
# Values are the SIH defaults in the PX4-Autopilot tree (main of 2025-02-14, commit 5b6e441612); paths are
# relative to that tree. The controller's gains are per unit mass and inertia (config/controller.yaml), so
# they are rescaled for this airframe. Keys: those of config/controller.yaml's model section.
name: px4_sih_quadx
description: "PX4 SIH quadx (sihsim_quadx): 1 kg, pitch inertia 0.025 kg m^2, 4 x 5 N"
model:
  # src/modules/simulation/simulator_sih/sih_params.c:53  PARAM_DEFINE_FLOAT(SIH_MASS, 1.0f)
  mass_kg: 1.0
  # src/modules/simulation/simulator_sih/sih_params.c:81  PARAM_DEFINE_FLOAT(SIH_IYY, 0.025f)  (pitch axis)
  inertia_kg_m2: 0.025
  # src/modules/simulation/simulator_sih/sih_params.c:150 PARAM_DEFINE_FLOAT(SIH_T_MAX, 5.0f) per rotor;
  # src/modules/simulation/simulator_sih/sih.cpp:321: T = T_MAX (u0 + u1 + u2 + u3), u in [0, 1] -> 4 x 5 N.
  # (The companion plans with at most what its thrust map can deliver: see thrust_map in config/companion_px4.yaml.)
  max_thrust_n: 20.0
  # src/modules/simulation/simulator_sih/sih_params.c:198 PARAM_DEFINE_FLOAT(SIH_L_PITCH, 0.2f);
  # sih.cpp:323: M_pitch = L_PITCH T_MAX (u0 - u1 + u2 - u3), at most 0.2 m x 5 N x 2 = 2.0 N m
  max_moment_nm: 2.0
  # the same arm bounds the moment by the thrust: two rotor pairs at a, b in [0, 1] give F = 2 T_MAX (a + b),
  # M = 2 L_PITCH T_MAX (a - b), so |M| <= L_PITCH min(F, 20 N - F) (companion/model/params.py). SIH's arm is
  # 0.2 m, but shipped 0 (the box alone): with 0.2, 2 of 3 flights of a_sitl stalled at the disk and escaped
  # under it (final error 5.7 m and 0.6 m on the truth), none of 5 without it (docs/sitl-px4.md)
  moment_arm_m: 0.0
  gravity_m_s2: 9.81
# Not modelled by the planar controller (for reference): motor lag SIH_T_TAU 0.05 s (sih_params.c:327,
# sih.cpp:312), linear drag SIH_KDV 1.0 N/(m/s) (sih_params.c:215, sih.cpp:325), hover at
# m g / (4 T_MAX) = 0.49 of full thrust while PX4's MPC_THR_HOVER defaults to 0.5
# (src/modules/mc_pos_control/multicopter_position_control_params.c:49).
