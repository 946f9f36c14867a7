"""Tests of parameter perturbation, band-limited disturbances and sensor models."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.sim.arm import ArmParams
from companion.sim.disturbance import BandLimitedDisturbance, perturb_params
from companion.sim.quadrotor import QuadrotorParams
from companion.sim.sensors import (
    DelayLine,
    ForceSensorModel,
    JointEncoderModel,
    PoseSensorModel,
)

# --------------------------------------------------------------------------------------
# perturb_params
# --------------------------------------------------------------------------------------


def test_perturb_params_scales_positive_fields_within_bounds() -> None:
    nominal = ArmParams(tool_mass_kg=0.2)
    perturbed = perturb_params(nominal, 0.05, np.random.default_rng(1))
    assert isinstance(perturbed, ArmParams)
    assert perturbed.gravity_m_s2 == nominal.gravity_m_s2
    assert perturbed.joint_damping_nm_s == (0.0, 0.0, 0.0)  # zero stays zero
    pairs = [
        *zip(perturbed.link_masses_kg, nominal.link_masses_kg, strict=True),
        *zip(perturbed.link_lengths_m, nominal.link_lengths_m, strict=True),
        (perturbed.tool_mass_kg, nominal.tool_mass_kg),
    ]
    ratios = np.array([new / old for new, old in pairs])
    assert np.all(np.abs(ratios - 1.0) <= 0.05)
    assert np.all(ratios != 1.0)
    assert len(set(np.round(ratios, 12))) == len(ratios)  # independent draws per element


def test_perturb_params_is_deterministic_per_seed_and_respects_exclude() -> None:
    nominal = QuadrotorParams()
    a = perturb_params(nominal, 0.05, np.random.default_rng(3))
    b = perturb_params(nominal, 0.05, np.random.default_rng(3))
    c = perturb_params(nominal, 0.05, np.random.default_rng(4))
    assert a == b
    assert a != c
    assert a.rotor_inertia_kg_m2 == 0.0
    kept = perturb_params(nominal, 0.05, np.random.default_rng(3), exclude=("max_thrust_n",))
    assert kept.max_thrust_n == nominal.max_thrust_n
    assert kept.mass_kg != nominal.mass_kg


def test_perturb_params_fraction_spreads_uniformly() -> None:
    rng = np.random.default_rng(0)
    masses = np.array([perturb_params(QuadrotorParams(), 0.2, rng).mass_kg for _ in range(4000)])
    ratio = masses / 2.32
    assert ratio.min() >= 0.8
    assert ratio.max() <= 1.2
    assert ratio.mean() == pytest.approx(1.0, abs=0.01)
    assert ratio.std() == pytest.approx(0.4 / math.sqrt(12), rel=0.05)


def test_perturb_params_leaves_non_float_fields_alone() -> None:
    @dataclass(frozen=True)
    class Mixed:
        count: int = 3
        flag: bool = True
        negative: float = -1.0
        gain: float = 2.0

    out = perturb_params(Mixed(), 0.1, np.random.default_rng(0))
    assert (out.count, out.flag, out.negative) == (3, True, -1.0)
    assert out.gain != 2.0
    with pytest.raises(TypeError):
        perturb_params(3.0, 0.1, np.random.default_rng(0))


# --------------------------------------------------------------------------------------
# BandLimitedDisturbance
# --------------------------------------------------------------------------------------


def test_disturbance_is_seeded_and_deterministic() -> None:
    a = BandLimitedDisturbance((1.0, 2.0), bandwidth_hz=3.0, seed=5)
    b = BandLimitedDisturbance((1.0, 2.0), bandwidth_hz=3.0, seed=5)
    c = BandLimitedDisturbance((1.0, 2.0), bandwidth_hz=3.0, seed=6)
    times = np.linspace(0.0, 10.0, 101)
    va = np.array([a.value(t) for t in times])
    assert va.shape == (101, 2)
    np.testing.assert_array_equal(va, [b.value(t) for t in times])
    assert np.max(np.abs(va - [c.value(t) for t in times])) > 0.1
    # A pure function of time: the order of queries does not matter.
    np.testing.assert_array_equal(a.value(3.3), b.value(3.3))


def test_disturbance_rms_matches_amplitude() -> None:
    amplitude = (0.5, 2.0, 0.0)
    dist = BandLimitedDisturbance(amplitude, bandwidth_hz=2.0, seed=11, components=12)
    times = np.arange(0.0, 2000.0, 0.01)
    samples = np.sum(
        dist.weights[None, :, :] * np.sin(dist._omega[None] * times[:, None, None]
                                          + dist.phases_rad[None]),
        axis=2,
    )
    np.testing.assert_array_equal(samples[1234], dist.value(times[1234]))
    rms = np.sqrt(np.mean(samples**2, axis=0))
    np.testing.assert_allclose(rms[:2], amplitude[:2], rtol=0.02)
    assert np.all(samples[:, 2] == 0.0)
    assert np.all(dist.value(17.3)[2] == 0.0)


def test_disturbance_respects_bandwidth() -> None:
    bandwidth = 1.5
    dist = BandLimitedDisturbance((1.0,), bandwidth_hz=bandwidth, seed=2, components=16)
    assert np.all(dist.frequencies_hz > 0.0)
    assert np.all(dist.frequencies_hz <= bandwidth)
    # Stratified: the band is covered, including its upper quarter.
    assert np.max(dist.frequencies_hz) > 0.75 * bandwidth
    dt = 0.02
    times = np.arange(0.0, 400.0, dt)
    signal = np.array([dist.value(t)[0] for t in times])
    spectrum = np.abs(np.fft.rfft(signal * np.hanning(signal.size))) ** 2
    freqs = np.fft.rfftfreq(signal.size, dt)
    out_of_band = spectrum[freqs > 1.2 * bandwidth].sum() / spectrum.sum()
    assert out_of_band < 1e-6


def test_disturbance_is_smooth_for_any_step() -> None:
    dist = BandLimitedDisturbance((1.0,), bandwidth_hz=5.0, seed=1)
    h = 1e-4
    # Derivative bounded by 2 pi B sum |a_i|: no jumps between nearby instants.
    bound = 2 * math.pi * 5.0 * np.abs(dist.weights).sum()
    for t in np.linspace(0.0, 5.0, 200):
        slope = (dist.value(t + h)[0] - dist.value(t)[0]) / h
        assert abs(slope) <= bound


# --------------------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------------------


def test_force_sensor_off_is_exact_pass_through() -> None:
    sensor = ForceSensorModel()
    values = [0.0, 1.2345678901, -3.0, 5.000000001]
    assert [sensor.measure(0.001 * i, v) for i, v in enumerate(values)] == values


def test_force_sensor_noise_and_bias_statistics() -> None:
    sensor = ForceSensorModel(noise_std_n=0.1, bias_n=0.3, seed=4)
    samples = np.array([sensor.measure(1e-3 * i, 5.0) for i in range(20000)])
    assert samples.mean() == pytest.approx(5.3, abs=0.005)
    assert samples.std() == pytest.approx(0.1, rel=0.03)
    again = ForceSensorModel(noise_std_n=0.1, bias_n=0.3, seed=4)
    assert again.measure(0.0, 5.0) == samples[0]


def test_force_sensor_quantisation_step() -> None:
    sensor = ForceSensorModel(resolution_n=0.05)
    true = np.linspace(-1.0, 1.0, 977)
    measured = np.array([sensor.measure(0.0, f) for f in true])
    steps = measured / 0.05
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.max(np.abs(measured - true)) <= 0.025 + 1e-12
    assert len(np.unique(np.round(steps))) == 41


def test_force_sensor_delay() -> None:
    sensor = ForceSensorModel(delay_s=0.005)
    dt = 0.001
    out = [sensor.measure(i * dt, float(i)) for i in range(20)]
    # Before 5 ms of history exists, the oldest value; then the value from 5 ms ago.
    assert out[:6] == [0.0] * 6
    assert out[6:] == [float(i - 5) for i in range(6, 20)]


def test_delay_line_with_irregular_stamps() -> None:
    line: DelayLine[str] = DelayLine(0.01)
    assert line.push(0.0, "a") == "a"
    assert line.push(0.004, "b") == "a"
    assert line.push(0.0105, "c") == "a"  # newest at or before 0.0005 is "a"
    assert line.push(0.0141, "d") == "b"  # newest at or before 0.0041 is "b"
    assert line.push(0.03, "e") == "d"
    with pytest.raises(ValueError):
        DelayLine(-1.0)


def test_pose_sensor_noise_statistics_and_delay() -> None:
    sensor = PoseSensorModel(position_noise_m=0.01, attitude_noise_rad=0.002, seed=9)
    pos = np.array([1.0, 2.0, 3.0])
    att = np.array([0.1, -0.1, 0.5])
    vel = np.array([0.3, 0.0, -0.3])
    rate = np.array([0.0, 0.1, 0.0])
    samples = [sensor.measure(i * 1e-3, pos, att, vel, rate) for i in range(5000)]
    positions = np.array([s[0] for s in samples])
    attitudes = np.array([s[1] for s in samples])
    np.testing.assert_allclose(positions.mean(axis=0), pos, atol=1e-3)
    np.testing.assert_allclose(positions.std(axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(attitudes.std(axis=0), 0.002, rtol=0.05)
    assert all(np.array_equal(s[2], vel) and np.array_equal(s[3], rate) for s in samples)

    delayed = PoseSensorModel(delay_s=0.02)
    for i in range(50):
        t = i * 0.01
        out = delayed.measure(t, (t, 0.0, 0.0), ZERO3, ZERO3, ZERO3)
        assert out[0][0] == pytest.approx(max(0.0, t - 0.02))


ZERO3 = (0.0, 0.0, 0.0)


def test_pose_sensor_off_is_exact_pass_through() -> None:
    sensor = PoseSensorModel()
    values = ([1.5, -2.0, 3.25], [0.1, 0.2, 0.3], [4.0, 5.0, 6.0], [0.7, 0.8, 0.9])
    out = sensor.measure(0.0, *values)
    for got, want in zip(out, values, strict=True):
        np.testing.assert_array_equal(got, want)


def test_joint_encoder_quantisation_and_pass_through() -> None:
    exact = JointEncoderModel()
    q, qd = np.array([0.123456789, -1.0, 2.5]), np.array([0.1, 0.2, -0.3])
    got_q, got_qd = exact.measure(q, qd)
    np.testing.assert_array_equal(got_q, q)
    np.testing.assert_array_equal(got_qd, qd)

    resolution = 2 * math.pi / 4096
    encoder = JointEncoderModel(resolution_rad=resolution)
    rng = np.random.default_rng(0)
    for _ in range(200):
        qq = rng.uniform(-3, 3, size=3)
        measured, _ = encoder.measure(qq, qd)
        counts = measured / resolution
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert np.max(np.abs(measured - qq)) <= 0.5 * resolution + 1e-12


def test_joint_encoder_noise_statistics() -> None:
    encoder = JointEncoderModel(noise_rad=1e-3, seed=2, velocity_noise_rad_s=0.01)
    q = np.zeros(3)
    samples = [encoder.measure(q, q) for _ in range(5000)]
    angles = np.array([s[0] for s in samples])
    rates = np.array([s[1] for s in samples])
    np.testing.assert_allclose(angles.std(axis=0), 1e-3, rtol=0.05)
    np.testing.assert_allclose(rates.std(axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(angles.mean(axis=0), 0.0, atol=1e-4)


def test_pose_sensor_two_channels_have_their_own_delays() -> None:
    sensor = PoseSensorModel(delay_s=0.005, attitude_delay_s=0.002, rate_delay_s=0.001)
    for i in range(40):
        t = i * 1e-3
        pos, att, vel, rate = sensor.measure(t, (t, 0, 0), (t, 0, 0), (t, 0, 0), (t, 0, 0))
        assert pos[0] == pytest.approx(max(0.0, t - 0.005))
        assert vel[0] == pytest.approx(max(0.0, t - 0.005))
        assert att[0] == pytest.approx(max(0.0, t - 0.002))
        assert rate[0] == pytest.approx(max(0.0, t - 0.001))


@pytest.mark.slow  # 500,000 samples: the stationary std needs hundreds of correlation times
def test_pose_sensor_attitude_wander_and_rate_bias() -> None:
    # Gauss-Markov wander: stationary std and correlation time, whatever the call rate
    for dt in (1e-3, 4e-3):
        sensor = PoseSensorModel(attitude_drift_rad=0.001, attitude_drift_time_s=0.5, seed=3)
        n = round(400.0 / dt)
        drift = np.array([sensor.measure(i * dt, ZERO3, ZERO3, ZERO3, ZERO3)[1] for i in range(n)])
        np.testing.assert_allclose(drift.std(axis=0), 0.001, rtol=0.15)
        lag = round(0.5 / dt)
        x = drift[:, 0] - drift[:, 0].mean()
        corr = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
        assert corr == pytest.approx(math.exp(-1.0), abs=0.12)
    # constant rate bias of the given size, white noise on top, positions untouched
    sensor = PoseSensorModel(rate_bias_rad_s=0.0005, rate_noise_rad_s=0.003, seed=4)
    rates = np.array([sensor.measure(i * 1e-3, ZERO3, ZERO3, ZERO3, ZERO3)[3] for i in range(20000)])
    np.testing.assert_allclose(np.abs(rates.mean(axis=0)), 0.0005, atol=1e-4)
    np.testing.assert_allclose(rates.std(axis=0), 0.003, rtol=0.05)


def test_build_sensor_models_from_settings() -> None:
    from companion.profiles.profile import load_study_profile
    from companion.sim.sensors import ForceSensorModel, build_sensor_models

    off = build_sensor_models(load_study_profile("coupled").sensors, 1)
    values = ([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], [4.0, 5.0, 6.0], [0.7, 0.8, 0.9])
    for got, want in zip(off["pose_model"].measure(0.0, *values), values, strict=True):
        np.testing.assert_array_equal(got, want)
    assert isinstance(off["force_model"], ForceSensorModel)
    on = build_sensor_models(load_study_profile("realistic-coupled").sensors, 1)
    pose = on["pose_model"]
    assert pose.noise_std == (0.0002, 0.00003, 0.005, 0.003)
    assert pose.attitude_drift_rad == 0.001
