# Realistic sensors and what the controllers need for them: the sensor model of
# plant.yaml switched on, latency compensation and filtering on the controller side, and
# gentler translation gains.
# Included by the realistic-coupled scenario and the app's sim profile (config/app/sim.yaml).
sensors:
  enabled: true
# While the tool presses on the wall the platform's pitch is scheduled by Eq. 12 from the
# desired force and x only trims slow drift: every x correction is a pitch change, and the
# arm has to undo each milliradian of pitch (~0.4 mm of tool, ~4 N on this wall) in its
# own loop. The arm absorbs the platform's slow drift kinematically (level frame).
platform:
  contact_x:    # lambda = kappa = 5 /s (a quarter of the free-flight x gains)
    surface: {alpha1: 2.625, beta1: 0.125, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 0.625, beta2: 0.125, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.05, boundary_layer: 0.02}
  # y and z at half the ideal-sensor gains (lambda = kappa = 10 /s and 40 /s): with 5 ms of
  # position latency the full gains chase the body's jiggle against the arm
  y:
    surface: {alpha1: 5.25, beta1: 0.25, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 1.25, beta2: 0.25, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.1, boundary_layer: 0.02}
  z:
    surface: {alpha1: 21.0, beta1: 1.0, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 5.0, beta2: 1.0, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.4, boundary_layer: 0.02}
# The impedance loop is a proportional force loop at DC (909 N/m with Table 1): a static
# tracking error of the arm or of its wall distance stays a static force error (0.03 mm =
# 0.03 N, what the pose noise leaves). A force trim removes it (control.impedance), bounded
# to 0.2 mm and integrating only within 0.5 N of the setpoint: hold-phase error RMS of
# `companion --sim --speed inf`, seeds 1-16, 0.045 -> 0.041 N mean, 0.052 -> 0.046 N worst.
# 3.3 mm/(N s) = 3 /s x (1/k + 1/k_t).
arm:
  impedance:
    force_trim_gain_m_n_s: 0.0033
# Latency compensation and filtering on the controller side (companion.control.vehicle_controller,
# companion.control.state_predictor). Without it the 2 ms old pitch rate in the arm's
# level-frame joint rate (qd1 - pitch rate) and in the attitude loop, and the 5 ms old
# velocity in the z and y loops, make the arm, the body and the wall oscillate (~40 Hz).
estimation:
  enabled: true
  attitude_latency_s: 0.002     # = sensors.attitude_delay_s (nominal, from the time stamps)
  position_latency_s: 0.005     # = sensors.pose_delay_s
  # mocap position on the vehicle CoM: complementary filter (thrust model at high
  # frequency), so 0.2 mm of mocap noise does not reach the x/y/z loops as torque noise
  position_bandwidth_hz: 2.0
  velocity_bandwidth_hz: 3.0
  # the x/y/z loops damp the body's velocity below this and the vehicle CoM's above it:
  # the body's fast swing about the CoM (0.7 kg of arm) fed back through x makes the pitch
  # setpoint and torque alternate every platform step
  translation_offset_bandwidth_hz: 20.0
  # `attitude` output mode (MAVLink): the torques are the autopilot's; the predictor models
  # its attitude loop (the simulated autopilot's tuning, sim/flight_controller.py; on PX4
  # the closed-loop bandwidth of MC_*_P / MC_*RATE_*). Unused in thrust_torque mode.
  autopilot_attitude_wn_rad_s: [35.0, 35.0, 20.0]
  autopilot_attitude_zeta: 0.85
  # while pressing, the arm's wall distance is the tool's own measurement
  # (x_tool(q_level) - F / k_t): mocap noise and the attitude's slow wander are common to
  # the tool and its reference and drop out (a 1 mrad wander would otherwise be ~0.3 mm of
  # tool, ~0.3 N through the impedance: measured 0.57 N without this). 400 Hz at a 1 kHz
  # loop: nearly pass-through.
  contact_wall_bandwidth_hz: 400.0
  contact_wall_min_force_n: 0.5
  # while pressing, the tool's velocity along the wall is the force's rate (F / k_t
  # differentiated) below this and the kinematics' above (VehicleController.contact_velocity):
  # the kinematic velocity carries the pose's velocity noise and 3 mrad/s of gyro noise on
  # ~0.4 m of lever, and the task-space law turns a velocity error below ~30 Hz into ~0.01 s
  # of tool position, ~100 N per m/s on this wall. Hold error RMS of `companion --sim
  # --speed inf`, seed 1: 0.043 N without, 0.031 / 0.027 / 0.026 / 0.025 N at 30 / 80 / 150 /
  # 300 Hz (switching off the pose's position and velocity noise instead: 0.028 N; the
  # gyro's: 0.034 N; the encoders' or the force sensor's: 0.043 / 0.042 N). Only on a wall
  # the touch shows about as stiff as assumed: on a 2x wall it was 0.18 N against 0.06 N.
  contact_velocity_bandwidth_hz: 150.0
