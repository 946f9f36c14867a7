# Controller gains. Table 1 of the paper, read as paper-notes.md says (mu2, nu2 = 3/5, 5/3),
# and sized for the onboard loop rates where Table 1 cannot be used as printed:
# - the sliding-surface exponents mu1/nu1 = 3/5 are Table 1's;
# - the fractional powers are continued smoothly inside `eps` (erratum 2);
# - reaching gains are chosen so that the slope dK/ds times the control period stays
#   below ~1 (Table 1's alpha2 = 600 at 500 Hz chatters; paper-notes "Step size matters");
# - the robust term uses a boundary layer instead of sgn;
# - x/y get their own, gentler gains (Table 1's make the x/y -> attitude cascade diverge).
# Units: e in m (positions, task x/z) or rad (angles, joints); s in e-units per second.
platform:
  rate_hz: 500.0
  output_mode: thrust_torque
  max_tilt_rad: 0.35
  # Slopes near zero (what discrete time sees): surface lambda = alpha1 + 1.2 beta1 eps^-0.4,
  # reaching kappa = 1.2 alpha2 eps^-0.4 + robust / boundary_layer, both in 1/s here
  # (platform laws are accelerations, Eq. 19). lambda = kappa gives critical damping.
  x: &xy        # lambda = kappa = 20 /s: five times slower than the attitude loop
    surface: {alpha1: 10.5, beta1: 0.5, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 2.5, beta2: 0.5, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.2, boundary_layer: 0.02}
  y: *xy
  # x gains while the tool presses on the wall (coupled scenarios set them); null = x gains
  contact_x: null
  # a switch between the x and contact_x gains is blended over this [s] (bumpless; 0 = at
  # once). Longer than both x loops' time constants (1/5 s, 1/20 s): switched at once, the
  # free-flight gains on the 25 mm the contact gains had let an unknown stiffer wall push
  # the platform back stepped the pitch setpoint to its limit.
  gain_handover_s: 1.0
  z:            # lambda = kappa = 80 /s
    surface: {alpha1: 42.0, beta1: 2.0, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 10.0, beta2: 2.0, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.8, boundary_layer: 0.02}
  roll: &att    # lambda = kappa = 100 /s
    surface: {alpha1: 43.0, beta1: 3.0, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 12.5, beta2: 2.0, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 1.0, boundary_layer: 0.02}
  pitch: *att
  yaw: *att
  # rbfnn-paper: Table 1 as printed (alpha1, beta1, mu1/nu1 = 200, 20, 3/5; alpha2, beta2,
  # mu2, nu2 = 600, 200, 3/5, 5/3), sgn switching; the robust gain D + Y is not given
  # (paper-notes item 10): 1.0. x/y keep the gentle gains: Table 1's diverge there.
  paper_gains:
    x: *xy
    y: *xy
    z: &table1_platform
      surface: {alpha1: 200.0, beta1: 20.0, mu1: 3, nu1: 5, eps: 0.001}
      reaching: {alpha2: 600.0, beta2: 200.0, mu2: 0.6, nu2: 1.6667, eps: 0.001, robust: 1.0, boundary_layer: 0.0}
    roll: *table1_platform
    pitch: *table1_platform
    yaw: *table1_platform
  # network of rbfnn-paper: Table 1 exactly (c = -2..2, b = 5, W0 = 0, xi = 0.4)
  paper_network:
    centre_values: [-2.0, -1.0, 0.0, 1.0, 2.0]
    width: 5.0
    learning_rate: 0.4
  # rbfnn: residual acceleration per channel, normalised inputs, bias unit, projection
  network:
    centre_values: [-2.0, -1.0, 0.0, 1.0, 2.0]
    width: 2.0
    learning_rate: 5.0
    leakage: 0.0
    max_weight_norm: 5.0
    dead_zone: 0.0005
    input_scale: [0.01, 0.05, 5.0, 2.0, 2.0]
    bias_unit: true
    # position channels only: on roll/pitch/yaw the residual learnt nothing measurable
    # (paper-platform and coupled errors equal to 3 digits) and cost 10 us a step
    attitude_channels: false

arm:
  rate_hz: 1000.0
  # Reaching gains in acceleration units [1/s], shaped by the nominal inertia: the law is
  # F = B_eta (eta_r_ddot - K(s)) + ..., so every axis sees s_dot = -K(s) whatever its
  # inertia and the coupling between the axes (companion/control/arm_controller.py). With
  # torque-unit gains sized per axis (kappa_i / B_ii = 200 /s) the off-diagonal inertia of
  # the light wrist gave the sampled loop an eigenvalue near -3.8 at 1 kHz: a torque that
  # flipped every step. Slopes at zero: surface lambda = alpha1 + 1.2 beta1 eps^-0.4 =
  # 200 /s, reaching kappa = 1.2 alpha2 eps^-0.4 + robust / boundary_layer = 100 + 100 =
  # 200 /s; (lambda + kappa) T = 0.4 at 1 kHz, 0.8 at 500 Hz (the bound is 2).
  # `companion.study.stability` measures the sampled loop's eigenvalues: spectral radius
  # of the fast modes and no eigenvalue below -0.3 at 500, 1000 and 2000 Hz.
  inertia_scaled_reaching: true
  joint1: &arm_axis
    surface: &arm_surface {alpha1: 80.0, beta1: 6.3, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 10.0, beta2: 4.0, mu2: 0.6, nu2: 1.6667, eps: 0.005, robust: 1.0, boundary_layer: 0.01}
  joint2: *arm_axis
  joint3: *arm_axis
  task_x: *arm_axis
  task_z: *arm_axis
  task_phi: *arm_axis
  wall_tracker:       # the wall found online (companion/control/wall_estimator.py)
    enabled: true
  impedance:          # Table 1: m, l, k = 1, 500, 1000; k_t, l_t = 10000, 10
    mass_kg: 1.0
    damping_n_s_m: 500.0
    stiffness_n_m: 1000.0
    target_stiffness_n_m: 10000.0
    target_damping_n_s_m: 10.0
  network:            # rbfnn: joint-torque residual on top of the nominal law
    centres: 8
    width: 2.0
    seed: 7
    learning_rate: 3.0
    leakage: 0.0
    max_weight_norm: 20.0
    dead_zone: 0.0001
    posture_centre_rad: [0.46, 0.79, 0.31]
    posture_scale_rad: 1.0
    freeze_above_force_n: 0.05
    freeze_average_s: 0.5   # frozen at the touch: the weights' mean, not a few-Hz disturbance
  # rbfnn-paper: Table 1 as printed (lambda1, rho1, zeta1/varsigma1 = 100, 20, 3/5;
  # lambda2, rho2, zeta2 = 20, 20, 3/5 with the second exponent 5/3, erratum 6), sgn
  # switching, D + Y = 1.0 (not given), the same law in joint space for the approach.
  paper_gains:
    joint1: &table1_arm
      surface: {alpha1: 100.0, beta1: 20.0, mu1: 3, nu1: 5, eps: 0.001}
      reaching: {alpha2: 20.0, beta2: 20.0, mu2: 0.6, nu2: 1.6667, eps: 0.001, robust: 1.0, boundary_layer: 0.0}
    joint2: *table1_arm
    joint3: *table1_arm
    task_x: *table1_arm
    task_z: *table1_arm
    task_phi: *table1_arm
  paper_network:      # rbfnn-paper: Table 1 (Gamma = 0.01), centres as the quadrotor's
    centre_values: [-2.0, -1.0, 0.0, 1.0, 2.0]
    width: 5.0
    learning_rate: 0.01
