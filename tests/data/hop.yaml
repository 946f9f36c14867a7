# A short mission for tests of the run folders: up 1 m and down again.
name: hop
phases:
  - {type: preflight, timeout_s: 5}
  - {type: arm, timeout_s: 5}
  - {type: takeoff, altitude_m: 1.0, tolerance_m: 0.05, timeout_s: 10}
  - {type: land, timeout_s: 20}
