# The app on the desk: every device simulated in-process (`companion --sim`).
include: [../vehicle.yaml, ../gains.yaml, ../plant.yaml, ../realistic.yaml]
app:
  mission: paper
  controller: rbfnn
  log_rate_hz: 50.0
  status_rate_hz: 5.0
  log_dir: runs/app
  on_stop: land
  stop_release_s: 1.0
  stop_retract_s: 2.0
  stow_joints_rad: [0.0, 0.0, 0.0]
  wall_estimation_rate_1_s: 0.5   # the wall is known only from where the tool met it
devices:
  autopilot: {backend: sim}
  joints: {backend: sim}
  force_sensor: {backend: sim}
sim:
  physics_rate_hz: 1000.0
  start_position_m: [0.0, 0.0, 0.0]
  wall_x_m: 1.7479           # goto x (1.0) + the approach target's x (0.7479)
  seed: 1
# Realistic sensors (noise, bias, quantisation, delay) and the controller-side latency
# compensation they need, from ../realistic.yaml. For ideal sensors set both
# `sensors.enabled=false` and `estimation.enabled=false`: the predictor would otherwise
# predict through latencies that are not there.
