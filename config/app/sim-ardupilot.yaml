# The desk simulation against the ArduCopter model (companion.sim.autopilot_models): its
# attitude input shaping, square-root angle controller and rate PIDs with the stock
# parameters, GUIDED attitude targets (GUID_TIMEOUT 3 s), BRAKE / LOITER / LAND.
#   companion --sim --speed inf --profile config/app/sim-ardupilot.yaml --mission hover
#   companion --sim --wire --profile config/app/sim-ardupilot.yaml --mission hover
#       (the MAVLink driver in ardupilot flavour against the emulator's ArduCopter)
include: [sim-wire.yaml, ../autopilot-attitude.yaml]
sim:
  autopilot_model: ardupilot
  autopilot_params: {ATC_INPUT_TC: 0.15}   # stock, as every other ATC_* (GUID_TIMEOUT 3 s, ANGLE_MAX 30 deg)
estimation:
  autopilot_attitude_tc_s: 0.15            # = ATC_INPUT_TC (the shaping dominates the lag)
