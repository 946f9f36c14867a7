# The autopilot-model check flight (issue 11): take off to 1.5 m, fly 1.5 m forward, hold
# there 10 s, fly back, land. No arm motion, no contact: what it measures is the platform
# loop behind the autopilot's attitude response (companion.flight_metrics: hold RMS, pitch
# RMS, largest tilt, touchdown speed, landing distance).
name: hover
description: "take off 1.5 m, 1.5 m forward, hold 10 s, return, land"
phases:
  - {type: preflight, timeout_s: 10}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.5, tolerance_m: 0.1, timeout_s: 20}
  # settle_s: the 10 s hold (the phase ends 10 s after the vehicle is within 0.3 m)
  - {type: goto, position_m: [1.5, 0.0, 1.5], speed_m_s: 0.5, tolerance_m: 0.3, settle_s: 10.0, timeout_s: 40}
  - {type: return, speed_m_s: 0.5, tolerance_m: 0.1, settle_s: 1.0, timeout_s: 30}
  - {type: land, timeout_s: 30}
