# The simulated world: what the controllers do NOT know.
plant:
  parameter_error: 0.05            # every plant parameter within +-5 % of nominal (Section 5.1)
  tool_mass_kg: 0.0                # unmodelled mass at the end effector
  platform_force_disturbance_n: 0.05   # band-limited lumped disturbance, RMS per axis
  platform_torque_disturbance_nm: 0.002
  arm_torque_disturbance_nm: 0.002   # the +-5 % parameter error is the paper's disturbance
  disturbance_bandwidth_hz: 2.0
  rotor_inertia_kg_m2: 0.0
  rotor_speed_rad_s: 0.0
  joint_damping_nm_s: 0.0
  wall_stiffness_n_m: 10000.0      # Table 1 k_t
  wall_damping_n_s_m: 10.0         # Table 1 l_t
  # The true wall against the one the mission and the controller assume (they never read
  # these): this far beyond the assumed position [m], moving along x by A sin(2 pi f t).
  wall_offset_m: 0.0
  wall_motion_amplitude_m: 0.0     # arm scenarios only
  wall_motion_hz: 0.0
sensors:
  enabled: false
  # Force/torque sensor at the tool.
  force_noise_n: 0.01
  force_bias_n: 0.005
  force_resolution_n: 0.002
  force_delay_s: 0.001
  # Pose, two channels (companion.sim.sensors.PoseSensorModel).
  # Position / velocity: motion capture fused in the autopilot's EKF. Optical mocap
  # latency end to end is ~6-7 ms at 200 Hz (Qualisys, ETH Zurich test: qualisys.com news
  # "real-time latency tests ... ETH Zurich"); Vicon static variability < 0.025 mm, mean
  # error 0.15 mm, dynamic error < 2 mm (Merriaux et al., Sensors 17(7):1591, 2017). We take
  # 0.2 mm white per sample (pessimistic: no mocap-rate smoothing) and 5 ms; velocity from
  # the EKF (mocap + accelerometer) a few mm/s.
  position_noise_m: 0.0002
  velocity_noise_m_s: 0.005
  pose_delay_s: 0.005
  # Attitude / rates: PX4 EKF2's output predictor propagates the delayed fusion horizon to
  # the current IMU sample with a complementary filter (docs.px4.io, "Using the ECL EKF"),
  # so attitude and rates leave the autopilot at IMU time; what remains is the link to
  # the companion (~1-2 ms: 2 ms here). Attitude is gyro-integrated: precise at high
  # frequency (0.03 mrad white), with a slow wander of ~1 mrad over seconds (the EKF's tilt
  # error as it trades gyro bias against accelerometer/mocap-yaw corrections).
  # Gyro white noise: 3.8 mdps/sqrt(Hz) (TDK ICM-42605 datasheet DS-000292; ICM-42688-P
  # 2.8, BMI088 14) = 6.6e-5 rad/s/sqrt(Hz), ~1.5 mrad/s over a 500 Hz band; 3 mrad/s
  # with airframe vibration. Residual bias after EKF2's gyro-bias estimation: 0.5 mrad/s.
  attitude_noise_rad: 0.00003
  attitude_drift_rad: 0.001
  attitude_drift_time_s: 5.0
  rate_noise_rad_s: 0.003
  rate_bias_rad_s: 0.0005
  attitude_delay_s: 0.002
  rate_delay_s: null           # = attitude_delay_s (gyro rates come with the attitude)
  joint_resolution_rad: 0.0001
  joint_noise_rad: 0.00002
