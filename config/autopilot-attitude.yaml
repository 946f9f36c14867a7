# The platform loop for a real autopilot's attitude loop (ArduCopter, PX4) in attitude
# output mode. Included by the autopilot-model and SITL profiles after sim-wire.yaml.
#
# The x/y virtual accelerations reach the vehicle through the autopilot's attitude
# response, a lag of 0.05-0.3 s (ArduCopter: ATC_INPUT_TC 0.15 s of input shaping, then
# angle P 4.5 and the rate PIDs; PX4: about 1 / MC_ROLL_P). Near zero error the x/y law is
# a = -(lambda + kappa) e_dot - lambda kappa e; behind a first-order lag tc the loop is
# stable only while lambda + kappa > tc lambda kappa (Routh). The free-flight gains of
# gains.yaml (lambda = kappa = 20 /s) fail that for any tc above 0.05 s: against
# ArduCopter SITL they limit-cycled at the tilt limit (pitch +-20 deg at 0.75 Hz, 1 cm of
# error already a full-tilt setpoint). Here lambda = kappa = 2.5 /s (an eighth of them):
# gain margin 2.7 at tc = 0.3 s, 16 at 0.05 s; 1 cm of error asks for 0.06 m/s^2
# (0.4 deg). The profile check (app_profile) refuses x/y gains with a margin below 2 for
# the declared estimation.autopilot_attitude_tc_s.
#
# The reaching law's robust term D sat(s / phi) gives 1.25 /s of kappa's 2.5 at zero error
# (D / phi), but only while |s| < phi = 0.02 m/s: at 5 cm of error the effective stiffness
# lambda kappa is 1.9 /s^2, not 6.25 (1.3 at 10 cm), and in 3 m/s of wind with 1 m/s gusts
# the hold swings +-0.2 m (hover mission, seed 1: RMS 0.150 m PX4 model, 0.109 m ArduCopter
# model). Tried: D = 0.25 m/s^2 over phi = 0.2 m/s (same slopes and Routh margins at zero
# error, linear ten times wider): in that wind hold RMS 0.065 / 0.061 m, landed 0.009 /
# 0.022 m, but in calm air behind ATC_INPUT_TC 0.3 s the hold's pitch setpoint went from
# 2.2 to 5.3 deg peak to peak (hold 11 -> 19 mm): the saturating term is what bounds the
# slow-attitude case's oscillation, so it stays.
platform:
  x: &xy_autopilot
    surface: {alpha1: 1.3125, beta1: 0.0625, mu1: 3, nu1: 5, eps: 0.001}
    reaching: {alpha2: 0.3125, beta2: 0.0625, mu2: 0.6, nu2: 1.6667, eps: 0.05, robust: 0.025, boundary_layer: 0.02}
  y: *xy_autopilot
  # rbfnn: the x/y/z residual network learns at a fifth of the free-flight rate. At the
  # full rate (5) its learnt acceleration chases the attitude lag and the hold grows into
  # an oscillation (PX4 model, MC_PITCH_P 4: +-0.4 m after 15 s, then the geofence;
  # ArduCopter model at ATC_INPUT_TC 0.3 s the same); at 1 both hold within 5 mm.
  network:
    learning_rate: 1.0
# The stowed arm is held along the thrust axis, not the true vertical (arm.hold_frame;
# companion.control.vehicle_controller.arm_joint_step): holding it vertical while the vehicle
# tilts to accelerate takes ~2.4 N m/rad x pitch at joint 1, whose reaction pitches the body
# further, and behind ArduCopter's stock attitude loop (3.6 N m/rad) the x loop then
# limit-cycled at 0.5-0.7 Hz. Hover mission, hold RMS / pitch setpoint peak to peak: ArduCopter
# model 22.5 mm / 5.1 deg with the level hold, 5.6 mm / 2.0 deg with this; PX4 model 37 mm /
# 6.8 deg, 8.9 mm / 2.2 deg (y, where the planar arm has no joint, held ~2 mm throughout).
# Measured from the body, joint 1 sees the arm's inertia reduced by the body's (nothing holds
# the body's pitch at the arm's rate in attitude mode): the law uses that one in this hold
# (companion.runtime.arm_loop ArmLoop._attitude_body_hold); with the full one joint 1 buzzed
# at ~190 Hz at its 18 N m limit throughout the flight (issue 11).
arm:
  hold_frame: body
