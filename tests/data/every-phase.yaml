# Every phase of the paper mission, shorter: 1 m take-off, a quick goto (1.5 m/s, as the
# fault-matrix mission), 2 s approach, 2 s ramp to 5 N,
# 2 s hold, quicker release and retract. The default test run's app flight
# (tests/test_app.py); the paper mission itself flies in the slow run.
name: every-phase
description: "the paper mission's phases, shortened (tests)"
phases:
  - {type: preflight, timeout_s: 10}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, timeout_s: 15}
  - {type: goto, position_m: [1.0, 0.0, 1.0], speed_m_s: 1.5, tolerance_m: 0.01, settle_s: 0.5, timeout_s: 15}
  - {type: approach, target: [0.7429, -0.3072, 1.56], duration_s: 2.0, timeout_s: 8}
  - type: contact
    max_force_n: 7.0
    max_penetration_m: 0.003
    timeout_s: 15
    profile:
      - {type: ramp, to_n: 5.0, duration_s: 2.0}
      - {type: hold, duration_s: 2.0}
  - {type: release, duration_s: 1.5, timeout_s: 5}
  - {type: retract, joints_rad: [0.0, 0.0, 0.0], duration_s: 2.0, timeout_s: 8}
  - {type: return, speed_m_s: 1.0, tolerance_m: 0.05, settle_s: 0.5, timeout_s: 20}
  - {type: land, timeout_s: 20}
