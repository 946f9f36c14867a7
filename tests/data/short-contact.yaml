# A short flight for tests: up, to the wall, press 3 N and hold long enough to be stopped.
name: short-contact
phases:
  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, tolerance_m: 0.05, timeout_s: 10}
  - {type: goto, position_m: [1.0, 0.0, 1.0], speed_m_s: 0.8, tolerance_m: 0.01, settle_s: 0.5, timeout_s: 15}
  # 5 mm short of the wall, as the shipped missions: the guarded move finds it (~0.5 s)
  - {type: approach, target: [0.7429, -0.3072, 1.56], duration_s: 2.0, timeout_s: 4}
  - type: contact
    max_force_n: 5.0
    max_penetration_m: 0.003
    timeout_s: 60
    profile:
      - {type: ramp, to_n: 3.0, duration_s: 1.0}
      - {type: hold, duration_s: 40.0}
  - {type: release, duration_s: 1.0, timeout_s: 3}
  - {type: retract, duration_s: 2.0, timeout_s: 4}
  - {type: land, timeout_s: 20}
