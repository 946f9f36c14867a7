# Every feature once: two gotos with yaw, a sine on top of a hold, a contact that ends
# at 0 N (so no release phase is needed before the second approach), a phase that may
# time out and continue, a retract to a custom posture, return to home, land.
name: everything
description: "every phase type and force segment, for tests and demos"
phases:
  - {type: preflight, timeout_s: 10}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.5, tolerance_m: 0.05, timeout_s: 15}
  - {type: goto, position_m: [0.5, 0.3, 2.0], yaw_rad: 0.0, speed_m_s: 0.8, tolerance_m: 0.05, settle_s: 0.5, timeout_s: 20}
  - {type: goto, position_m: [1.0, 0.0, 2.0], speed_m_s: 0.4, tolerance_m: 0.01, settle_s: 2.0, timeout_s: 20, on_timeout: continue}
  # 5 mm short of the wall (x 0.7479 at the paper's posture): the contact phase's guarded
  # move finds it. Ending at the wall, the tool touched it early whenever the platform
  # was a few tenths of a mm or mrad off (3.8 N in the `everything` approach).
  - {type: approach, target: [0.7429, -0.3072, 1.56], duration_s: 4.0, tolerance_m: 0.002, timeout_s: 8}
  - type: contact
    max_force_n: 6.0
    max_penetration_m: 0.003
    timeout_s: 20
    profile:
      - {type: ramp, to_n: 3.0, duration_s: 3.0}
      - {type: sine, amplitude_n: 1.0, frequency_hz: 0.5, duration_s: 4.0}
      - {type: step, to_n: 4.0, rise_s: 0.2}
      - {type: hold, duration_s: 2.0}
      - {type: ramp, to_n: 0.0, duration_s: 3.0}
  - {type: retract, joints_rad: [0.1, 0.2, 0.0], duration_s: 3.0, timeout_s: 6}
  - {type: return, position_m: [0.0, 0.0, 1.5], speed_m_s: 0.6, tolerance_m: 0.05, settle_s: 0.5, timeout_s: 25}
  - {type: land, timeout_s: 20}
