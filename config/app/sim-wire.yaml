# The app on the desk set up the way it flies onboard over MAVLink: the platform in
# attitude output mode at 250 Hz (what PX4 / ArduPilot take from a companion) and the pose
# streamed at 250 Hz, held between samples.
#   companion --sim --wire --profile config/app/sim-wire.yaml   the real MAVLink and CAN
#                                    drivers against the autopilot, servo and sensor emulators
#   companion --sim --profile config/app/sim-wire.yaml          the same in-process
include: [sim.yaml]
platform:
  output_mode: attitude
  rate_hz: 250.0
sensors:
  pose_stream_hz: 250.0   # --wire requests ATTITUDE and LOCAL_POSITION_NED at this rate
safety:
  contact_pose_stale_s: 0.016   # four periods of that stream (below telemetry_timeout_s)
