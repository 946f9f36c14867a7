# The app on the desk: every device simulated in-process (`companion --sim`).
include: [shipped:vehicle.yaml, shipped:gains.yaml, shipped:plant.yaml, shipped:realistic.yaml]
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
safety:                      # companion.safety.supervisor; every field: app_profile.SafetyCfg
  telemetry_timeout_s: 0.02  # the sim autopilot's state comes every physics step (1 kHz)
  contact_pose_stale_s: 0.01 # ten of its samples (a real autopilot's stream: the 0.04 s default)
  battery_min_v: 14.0        # 4S pack
  geofence: {min_m: [-1.0, -1.0, -0.5], max_m: [2.5, 1.0, 4.0]}
sim:
  physics_rate_hz: 1000.0
  start_position_m: [0.0, 0.0, 0.0]
  wall_x_m: 1.7479           # goto x (1.0) + 0.7479, the tool's x at the paper's contact posture
  seed: 1
  # PX4 COM_OF_LOSS_T: how long the autopilot flies the last setpoint after the stream
  # stops. In contact 1 s (PX4's default) of the last thrust and torques is enough to flip
  # the vehicle after a link loss: set it short for contact work (docs/onboard.md)
  offboard_loss_timeout_s: 0.1
  # the arm's servos as an MIT CAN bus at 1 kHz has them: a torque command acts from the
  # next exchange, one period late (the controllers predict across it: estimation below)
  joint_command_delay_ticks: 1
estimation:
  joint_command_delay_ticks: 1
# Realistic sensors (noise, bias, quantisation, delay) and the controller-side latency
# compensation they need, from ../realistic.yaml. For ideal sensors set both
# `sensors.enabled=false` and `estimation.enabled=false`: the predictor would otherwise
# predict through latencies that are not there.
