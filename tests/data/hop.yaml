# A mission for tests of the run folders: up 1 m, then hover (three minutes) until the test
# stops the flight, so that it is still flying whatever the machine's load.
name: hop
phases:
  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, tolerance_m: 0.05, timeout_s: 10}
  - {type: goto, position_m: [0.0, 0.0, 1.0], speed_m_s: 0.5, tolerance_m: 0.05, settle_s: 60, timeout_s: 90}
  - {type: goto, position_m: [0.0, 0.0, 1.0], speed_m_s: 0.5, tolerance_m: 0.05, settle_s: 60, timeout_s: 90}
  - {type: goto, position_m: [0.0, 0.0, 1.0], speed_m_s: 0.5, tolerance_m: 0.05, settle_s: 60, timeout_s: 90}
  - {type: land, timeout_s: 20}
