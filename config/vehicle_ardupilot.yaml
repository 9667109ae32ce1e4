# The bundled vehicle as an ArduCopter in 3D (sim-vehicle --config config/vehicle_ardupilot.yaml
# --connect tcpin:127.0.0.1:5760, like ArduPilot SITL). Every key not given here has the default of
# config/vehicle.yaml and config/vehicle_3d.yaml.
vehicle:
  dynamics: 3d                       # planar | 3d: 3d: a 6-DOF rigid body (dynamics_3d, config/vehicle_3d.yaml)
dynamics_3d:
  thrust_curve_factor: 0.3           # [0.0, 1.0]: the motors' curve = ArduPilot's MOT_THST_EXPO (read-only
                                     #   parameter), which its mixer inverts: force is F_max x the thrust demand
autopilot:
  profile: ardupilot                 # px4 | ardupilot: HEARTBEAT autopilot 3, ArduCopter mode numbers, GUIDED /
                                     #   GUIDED_NOGPS
  ardupilot_guid_options: 8          # [0, 16777216]: GUID_OPTIONS (bit 3 = 8: thrust is thrust, else a climb rate:
                                     #   0.5 holds altitude); settable over PARAM_SET
  ardupilot_guid_timeout_s: 3.0      # [s] (0.0, 60.0]: GUID_TIMEOUT: GUIDED levels after this long without a setpoint
