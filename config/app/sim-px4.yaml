# The desk simulation against the PX4 model (companion.sim.autopilot_models): attitude P on
# the quaternion error and the rate PIDs with the stock MC_* parameters, OFFBOARD entry
# rules (> 2 Hz for ~1 s before), COM_OF_LOSS_T 1 s then COM_OBL_RC_ACT (no RC: Return),
# AUTO.LOITER as a position hold. MC_ROLL_P / MC_PITCH_P 4 and hover thrust 0.49 are what
# the SIH quadrotor of PX4 SITL reported (issue 11); PX4's parameter default is 6.5.
#   companion --sim --speed inf --profile config/app/sim-px4.yaml --mission hover
#   companion --sim --wire --profile config/app/sim-px4.yaml --mission hover
include: [sim-wire.yaml, ../autopilot-attitude.yaml]
sim:
  autopilot_model: px4
  autopilot_params: {MC_ROLL_P: 4.0, MC_PITCH_P: 4.0, MPC_THR_HOVER: 0.49}   # rate PIDs stock
estimation:
  autopilot_attitude_tc_s: 0.25            # ~ 1 / MC_ROLL_P
