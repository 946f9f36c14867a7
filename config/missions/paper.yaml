# The paper's scenario as a mission (Section 5.2): take off, fly to the wall, approach
# with the arm in joint space, build up 5 N, hold, release, retract, return, land.
name: paper
description: "Fang & Mao Section 5.2 as one flight: 5 N held against the wall"
phases:
  - {type: preflight, timeout_s: 10}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 2.0, timeout_s: 15}
  - {type: goto, position_m: [1.0, 0.0, 2.0], speed_m_s: 0.5, tolerance_m: 0.01, settle_s: 2.0, timeout_s: 20}
  # 5 mm short of the wall (x 0.7479 at the paper's posture): the contact phase's guarded
  # move finds it. Ending at the wall, the tool touched it early whenever the platform
  # was a few tenths of a mm or mrad off (3.8 N in the `everything` approach).
  - {type: approach, target: [0.7429, -0.3072, 1.56], duration_s: 4.0, timeout_s: 8}
  - type: contact
    max_force_n: 7.0
    max_penetration_m: 0.003
    timeout_s: 15
    profile:
      - {type: ramp, to_n: 5.0, duration_s: 5.0}
      - {type: hold, duration_s: 5.0}
  - {type: release, duration_s: 3.0, timeout_s: 5}
  - {type: retract, joints_rad: [0.0, 0.0, 0.0], duration_s: 4.0, timeout_s: 8}
  - {type: return, speed_m_s: 0.5, tolerance_m: 0.05, settle_s: 1.0, timeout_s: 20}
  - {type: land, timeout_s: 20}
