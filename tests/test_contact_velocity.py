"""The tool's velocity while pressing: kinematics fused with the force sensor's penetration
(``VehicleController.contact_velocity``)."""

from __future__ import annotations

import math

import numpy as np

from companion.control.vehicle_controller import VehicleController
from companion.profiles.app_profile import load_app_profile
from companion.study import builders

DT = 0.001
Q = (0.46, 0.79, 0.31)  # the paper's contact posture [rad]
STILL = (0.0, 0.0, 0.0)


def _controller(bandwidth_hz: float) -> VehicleController:
    profile = load_app_profile(None, [f"estimation.contact_velocity_bandwidth_hz={bandwidth_hz}"])
    return builders.build_vehicle_controller(profile, builders.variant_of("ngftsmc"))


def _touch(vc: VehicleController, stiffness_n_m: float = 1e4, speed_m_s: float = 0.01) -> None:
    """The guarded move meets a wall of this stiffness at this speed (the touch check)."""
    for _ in range(20):
        assert vc.contact_velocity(DT, Q, STILL, speed_m_s, 0.0) == 0.0
    first = 0.15
    assert vc.contact_velocity(DT, Q, STILL, speed_m_s, first) == 0.0
    assert vc.contact_velocity(DT, Q, STILL, speed_m_s, first + stiffness_n_m * speed_m_s * DT) == 0.0


def _fused(vc: VehicleController, v_kin: np.ndarray, force: np.ndarray) -> np.ndarray:
    """The fused velocity [m/s] for kinematic velocities carried by the base (joints still),
    after a touch of the assumed wall."""
    _touch(vc)
    return np.array([v + vc.contact_velocity(DT, Q, STILL, float(v), float(f))
                     for v, f in zip(v_kin, force, strict=True)])


def _low_band(x: np.ndarray, hz: float) -> float:
    """RMS [same unit] of ``x`` below ``hz``, mean included."""
    spectrum = np.fft.rfft(x)
    spectrum[np.fft.rfftfreq(len(x), DT) >= hz] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(spectrum, len(x)) ** 2)))


def test_gyro_noise_and_a_velocity_bias_are_replaced_by_the_force_rate_below_the_crossover() -> None:
    """A tool at rest on the wall (5 N on 10 kN/m), the kinematic velocity with the noise a
    3 mrad/s gyro puts on ~0.4 m of lever (1.2 mm/s per sample) and a 0.5 mm/s bias, the
    force with the sensor's 0.01 N of noise: below 30 Hz, where the task-space loop turns
    velocity error into tool position, the error drops more than fourfold and the bias goes."""
    rng = np.random.default_rng(3)
    n = 5000
    v_kin = 0.0005 + 0.0012 * rng.standard_normal(n)
    force = 5.0 + 0.01 * rng.standard_normal(n)
    fused = _fused(_controller(50.0), v_kin, force)[1000:]  # after the start
    raw = v_kin[1000:]
    assert _low_band(fused, 30.0) < 0.25 * _low_band(raw, 30.0)
    assert float(np.mean(raw)) > 0.45e-3
    assert abs(float(np.mean(fused))) < 0.05e-3


def test_a_real_motion_passes_unchanged() -> None:
    """The tool really moving (a 5 Hz, 20 um oscillation into the wall): kinematics and force
    agree, and the fused velocity is the true one."""
    t = DT * np.arange(3000)
    w = 2.0 * math.pi * 5.0
    pen = 5e-4 + 2e-5 * np.sin(w * t)
    v_true = 2e-5 * w * np.cos(w * t)
    fused = _fused(_controller(50.0), v_true, 1e4 * pen)
    # the force's sample is the penetration at the tick, the kinematics the rate at it
    assert float(np.max(np.abs(fused - v_true))) < 0.05 * 2e-5 * w


def test_off_below_the_contact_force_and_without_a_bandwidth() -> None:
    vc = _controller(50.0)
    _touch(vc)
    assert vc.touch_stiffness_n_m is not None and abs(vc.touch_stiffness_n_m - 1e4) < 1.0
    assert vc.contact_velocity(DT, Q, STILL, 0.01, 0.3) == 0.0  # below contact_wall_min_force_n
    vc.contact_velocity(DT, Q, STILL, 0.0, 5.0)
    assert vc.contact_velocity(DT, Q, STILL, 0.01, 5.0) != 0.0  # pressing: corrected
    assert vc.contact_velocity(DT, Q, STILL, 0.01, 0.3) == 0.0  # and off again after the release
    plain = _controller(0.0)
    _touch(plain)
    plain.contact_velocity(DT, Q, STILL, 0.0, 5.0)
    assert plain.contact_velocity(DT, Q, STILL, 0.01, 5.0) == 0.0


def test_off_on_a_wall_the_touch_shows_much_stiffer_or_softer_than_assumed() -> None:
    """There the force's rate is not the tool's velocity (r times it on a wall r times
    stiffer; on a 10x wall the fused loop broke the contact): the kinematics alone."""
    for stiffness in (1e5, 2e3):
        vc = _controller(50.0)
        _touch(vc, stiffness)
        assert vc.touch_stiffness_n_m is not None and abs(vc.touch_stiffness_n_m / stiffness - 1.0) < 1e-6
        vc.contact_velocity(DT, Q, STILL, 0.0, 5.0)
        assert vc.contact_velocity(DT, Q, STILL, 0.01, 5.0) == 0.0
    slow = _controller(50.0)  # touched without moving (the wall came to the tool): no check possible
    _touch(slow, 1e4, speed_m_s=0.0)
    slow.contact_velocity(DT, Q, STILL, 0.0, 5.0)
    assert slow.contact_velocity(DT, Q, STILL, 0.01, 5.0) == 0.0
