# The arm mounted under the quadrotor (the paper simulated them apart): fly to the wall,
# approach with the arm in joint space, build up 5 N, hold, release. Reaction forces of
# the arm and of the wall act on the platform.
include: [../vehicle.yaml, ../gains.yaml, ../plant.yaml, ../realistic.yaml]
scenario:
  name: realistic-coupled
  kind: coupled
  description: "arm under the quadrotor, full reaction coupling, realistic sensors (noise, bias, quantisation, delay)"
  duration_s: 24.0
  controller: rbfnn
  seed: 1
  physics_rate_hz: 1000.0
  record_rate_hz: 500.0
  flight:
    start_position_m: [0.0, 0.0, 1.5]
    target_position_m: [1.0, 0.0, 2.0]
    start_s: 0.0
    end_s: 5.0
  approach:
    start_s: 6.0
    end_s: 10.0
    start_joints_rad: [0.0, 0.0, 0.0]
    target: [0.7479, -0.3072, 1.56]    # tool in the level frame at the arm base
  contact:
    force_n: 5.0
    ramp_start_s: 10.0
    ramp_end_s: 15.0
    hold_end_s: 20.0
    release_end_s: 23.0
