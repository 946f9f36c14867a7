# The short flight `companion scenario faults` injects each fault kind into: up, to the
# wall, press 3 N; every fault starts 1.5 s into the contact phase, in the hold.
name: fault-matrix
description: "fault matrix: 3 N held against the wall, a fault injected in the hold"
phases:
  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, tolerance_m: 0.05, timeout_s: 10}
  - {type: goto, position_m: [1.0, 0.0, 1.0], speed_m_s: 1.5, tolerance_m: 0.01, settle_s: 0.5, timeout_s: 15}
  # 5 mm short of the wall (x 0.7479 at the paper's posture): the contact phase's guarded
  # move finds it. Ending at the wall, the tool touched it early whenever the platform
  # was a few tenths of a mm or mrad off (3.8 N in the `everything` approach).
  - {type: approach, target: [0.7429, -0.3072, 1.56], duration_s: 1.5, timeout_s: 4}
  - type: contact
    max_force_n: 5.0
    max_penetration_m: 0.003
    timeout_s: 15
    profile:
      - {type: ramp, to_n: 3.0, duration_s: 0.5}
      - {type: hold, duration_s: 6.0}
  - {type: release, duration_s: 1.0, timeout_s: 3}
  - {type: retract, duration_s: 2.0, timeout_s: 4}
  - {type: land, timeout_s: 20}
