"""The pose predictor with held samples (companion.control.state_predictor): a telemetry
stream slower than the control loop repeats a sample for several ticks, and the predictor
has to integrate it forward through its age."""

from __future__ import annotations

import pytest

from companion.control.state_predictor import PosePredictor, PredictorConfig, SampleAge

DT = 0.001
MASS, INERTIA, G = 2.3, (0.03, 0.03, 0.05), 9.81


def _predictor(**kw: float) -> PosePredictor:
    return PosePredictor(PredictorConfig(MASS, INERTIA, G, attitude_delay_s=0.002, position_delay_s=0.005,
                                         **kw))


def test_sample_age_counts_ticks_since_the_counter_changed() -> None:
    age = SampleAge()
    seen = [age.update(seq, DT) for seq in (0, 0, 0, 1, 1, 2)]
    assert seen == pytest.approx([0.0, DT, 2 * DT, 0.0, DT, 0.0])


@pytest.mark.parametrize("hold_ticks", [1, 4])
def test_a_held_attitude_is_integrated_through_its_age(hold_ticks: int) -> None:
    """Pitch accelerating under a constant torque, sampled every ``hold_ticks`` with 2 ms of
    latency: the prediction matches the true pitch now on every tick, held or not."""
    tau = 0.03  # N m about y: 1 rad/s^2
    alpha = tau / INERTIA[1]
    p = _predictor()
    age = SampleAge()
    sample = (0.0, 0.0)
    worst = 0.0
    for k in range(1, 200):
        t = k * DT
        if k % hold_ticks == 0:
            t_meas = t - 0.002
            sample = (0.5 * alpha * t_meas**2, alpha * t_meas)
        a = age.update(k // hold_ticks, DT)
        att, rate = p.predict_attitude(DT, (0.0, sample[0], 0.0), (0.0, sample[1], 0.0), MASS * G,
                                       (0.0, tau, 0.0), attitude_age_s=a)
        if k > 10:
            worst = max(worst, abs(att[1] - 0.5 * alpha * t**2), abs(rate[1] - alpha * t))
    assert worst < 1e-9


def test_a_held_attitude_taken_as_fresh_lags_by_its_age() -> None:
    """The same run with the age ignored: a pitch-rate lag of alpha * age, the error the
    age removes (so the test above can fail)."""
    tau, hold = 0.03, 4
    alpha = tau / INERTIA[1]
    p = _predictor()
    sample = (0.0, 0.0)
    worst = 0.0
    for k in range(1, 200):
        t = k * DT
        if k % hold == 0:
            t_meas = t - 0.002
            sample = (0.5 * alpha * t_meas**2, alpha * t_meas)
        _, rate = p.predict_attitude(DT, (0.0, sample[0], 0.0), (0.0, sample[1], 0.0), MASS * G,
                                     (0.0, tau, 0.0))
        if k > 10:
            worst = max(worst, abs(rate[1] - alpha * t))
    assert worst == pytest.approx(alpha * (hold - 1) * DT, rel=1e-6)


def test_the_position_filter_corrects_once_per_held_sample() -> None:
    """Hover at constant velocity, position streamed every 4 ticks with 5 ms latency through
    the complementary filter: the estimate tracks the true position now (no sawtooth from
    re-using a sample as if it were new)."""
    v = 0.2  # m/s along x
    p = _predictor(position_bandwidth_hz=2.0, velocity_bandwidth_hz=3.0)
    age = SampleAge()
    meas = (0.0, 0.0)
    worst = 0.0
    for k in range(1, 3000):
        t = k * DT
        if k % 4 == 0:
            meas = (v * (t - 0.005), v)
        a = age.update(k // 4, DT)
        p.predict_attitude(DT, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), MASS * G, (0.0, 0.0, 0.0), attitude_age_s=a)
        e = p.update_position((meas[0], 0.0, 1.0), (meas[1], 0.0, 0.0), position_age_s=a)
        if k > 2000:
            worst = max(worst, abs(e.position_m[0] - v * t), abs(e.velocity_m_s[0] - v))
    assert worst < 1e-6
