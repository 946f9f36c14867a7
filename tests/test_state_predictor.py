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


TAU = 0.03  # N m about y: 1 rad/s^2
ALPHA = TAU / INERTIA[1]


def _worst_pitch_errors(hold_ticks: int, use_age: bool) -> tuple[float, float]:
    """Pitch accelerating under a constant torque, sampled every ``hold_ticks`` with 2 ms of
    latency: the worst error of the predicted pitch [rad] and pitch rate [rad/s] against the
    true ones now."""
    p = _predictor()
    age = SampleAge()
    sample = (0.0, 0.0)
    worst_att = worst_rate = 0.0
    for k in range(1, 200):
        t = k * DT
        if k % hold_ticks == 0:
            t_meas = t - 0.002
            sample = (0.5 * ALPHA * t_meas**2, ALPHA * t_meas)
        a = age.update(k // hold_ticks, DT) if use_age else 0.0
        att, rate = p.predict_attitude(DT, (0.0, sample[0], 0.0), (0.0, sample[1], 0.0), MASS * G,
                                       (0.0, TAU, 0.0), attitude_age_s=a)
        if k > 10:
            worst_att = max(worst_att, abs(att[1] - 0.5 * ALPHA * t**2))
            worst_rate = max(worst_rate, abs(rate[1] - ALPHA * t))
    return worst_att, worst_rate


@pytest.mark.parametrize("hold_ticks", [1, 4])
def test_a_held_attitude_is_integrated_through_its_age(hold_ticks: int) -> None:
    """The prediction matches the true pitch now on every tick, held or not."""
    assert max(_worst_pitch_errors(hold_ticks, use_age=True)) < 1e-9


def test_a_held_attitude_taken_as_fresh_lags_by_its_age() -> None:
    """The same run with the age ignored: a pitch-rate lag of alpha * age, the error the
    age removes (so the test above can fail)."""
    hold = 4
    _, worst_rate = _worst_pitch_errors(hold, use_age=False)
    assert worst_rate == pytest.approx(ALPHA * (hold - 1) * DT, rel=1e-6)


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
