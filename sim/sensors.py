"""Sensor models between the plant and the in-process drivers (seeded, deterministic).

With every parameter at its default (zero) a model is an exact pass-through; the
``realistic`` scenarios switch on noise, bias, quantisation and delay. Order of effects:
true value + bias + Gaussian noise, then quantisation, then transport delay.

Delay uses a time-stamped buffer: ``measure(t, ...)`` stores the new sample and returns the
newest stored sample whose stamp is <= t - delay (before enough history exists, the oldest
stored sample).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any, Generic, TypeVar

import numpy as np

__all__ = ["DelayLine", "ForceSensorModel", "JointEncoderModel", "PoseSensorModel", "build_sensor_models"]

T = TypeVar("T")

STAMP_TOLERANCE_S = 1e-9
"""Stamps within this of the cutoff count as at the cutoff (float sums of time steps)."""


class DelayLine(Generic[T]):
    """Time-stamped buffer returning the value as it was delay_s [s] ago."""

    def __init__(self, delay_s: float) -> None:
        if delay_s < 0.0:
            raise ValueError(f"delay_s must be >= 0, got {delay_s}")
        self.delay_s = float(delay_s)
        self._buffer: deque[tuple[float, T]] = deque()

    def push(self, t_s: float, value: T) -> T:
        """Store value stamped t_s [s]; return the newest value stamped <= t_s - delay_s."""
        if self.delay_s == 0.0:
            return value
        buffer = self._buffer
        buffer.append((t_s, value))
        cutoff = t_s - self.delay_s + STAMP_TOLERANCE_S
        # Drop samples that a newer one at or before the cutoff makes obsolete.
        while len(buffer) > 1 and buffer[1][0] <= cutoff:
            buffer.popleft()
        return buffer[0][1]


def _quantise(value: float, resolution: float) -> float:
    return round(value / resolution) * resolution if resolution > 0.0 else value


class ForceSensorModel:
    """Contact force sensor: bias [N], Gaussian noise std [N], resolution [N], delay [s]."""

    def __init__(
        self,
        noise_std_n: float = 0.0,
        bias_n: float = 0.0,
        resolution_n: float = 0.0,
        delay_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.noise_std_n = float(noise_std_n)
        self.bias_n = float(bias_n)
        self.resolution_n = float(resolution_n)
        self._rng = np.random.default_rng(seed)
        self._delay: DelayLine[float] = DelayLine(delay_s)

    def measure(self, t_s: float, true_force_n: float) -> float:
        """Measured force [N] at time t_s [s] for the true force [N]."""
        value = float(true_force_n) + self.bias_n
        if self.noise_std_n > 0.0:
            value += self.noise_std_n * float(self._rng.standard_normal())
        return self._delay.push(t_s, _quantise(value, self.resolution_n))


PoseSample = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
Vec3 = tuple[float, float, float]
PoseFloats = tuple[Vec3, Vec3, Vec3, Vec3]


class PoseSensorModel:
    """Platform state as the companion receives it: two channels with their own errors.

    * Position [m] and velocity [m/s] (motion capture fused in the autopilot's EKF):
      white noise ``position_noise_m`` / ``velocity_noise_m_s`` (std per axis), then the
      transport delay ``delay_s``.
    * Attitude [rad] and rates [rad/s] (the autopilot's IMU/EKF output predictor):
      attitude = true + slow wander + white noise ``attitude_noise_rad``; the wander is a
      first-order Gauss-Markov process per axis with std ``attitude_drift_rad`` and
      correlation time ``attitude_drift_time_s`` (discretised exactly over the time between
      calls, so its statistics do not depend on the call rate); rates = true + constant
      bias ``rate_bias_rad_s`` (per axis, signs drawn once from the seed) + white noise
      ``rate_noise_rad_s``; then the delay ``attitude_delay_s`` (rates: ``rate_delay_s``,
      None = the attitude's).

    ``attitude_delay_s=None`` (the default) uses ``delay_s`` for both channels: the old
    single-delay model. All parameters at zero: an exact pass-through. White-noise std is
    per sample (per call).
    """

    def __init__(
        self,
        position_noise_m: float = 0.0,
        attitude_noise_rad: float = 0.0,
        delay_s: float = 0.0,
        seed: int = 0,
        velocity_noise_m_s: float = 0.0,
        rate_noise_rad_s: float = 0.0,
        *,
        attitude_delay_s: float | None = None,
        attitude_drift_rad: float = 0.0,
        attitude_drift_time_s: float = 5.0,
        rate_bias_rad_s: float = 0.0,
        rate_delay_s: float | None = None,
    ) -> None:
        if attitude_drift_time_s <= 0.0:
            raise ValueError(f"attitude_drift_time_s must be > 0, got {attitude_drift_time_s}")
        self.noise_std = (
            float(position_noise_m),
            float(attitude_noise_rad),
            float(velocity_noise_m_s),
            float(rate_noise_rad_s),
        )
        self._draws, self._noise_at = _draw_offsets(self.noise_std)
        self.attitude_drift_rad = float(attitude_drift_rad)
        self.attitude_drift_time_s = float(attitude_drift_time_s)
        self._rng = np.random.default_rng(seed)
        # draws below come after the constructor's; with drift and bias at zero nothing is
        # drawn, so the white-noise sequence is the same as the single-delay model's
        rate_bias = np.zeros(3)
        if rate_bias_rad_s != 0.0:
            rate_bias = float(rate_bias_rad_s) * np.where(self._rng.random(3) < 0.5, -1.0, 1.0)
        self._rate_bias: tuple[float, ...] | None = tuple(rate_bias.tolist()) if rate_bias.any() else None
        # the models work on Python floats (elementwise the same IEEE operations as numpy on
        # 3-vectors, at a fraction of the per-call cost); the draws are numpy's
        self._drift: list[float] = [0.0, 0.0, 0.0]
        if self.attitude_drift_rad > 0.0:
            self._drift = (self.attitude_drift_rad * self._rng.standard_normal(3)).tolist()
        self._drift_t: float | None = None
        self._split = attitude_delay_s is not None
        self._delay: DelayLine[PoseFloats] = DelayLine(delay_s)
        att_delay = delay_s if attitude_delay_s is None else attitude_delay_s
        self._attitude_delay: DelayLine[Vec3] = DelayLine(att_delay)
        rate_delay = att_delay if rate_delay_s is None else rate_delay_s
        self._rate_delay: DelayLine[Vec3] = DelayLine(rate_delay)

    @property
    def attitude_drift(self) -> np.ndarray:
        """Current attitude wander [rad] (the slow part of the attitude error)."""
        return np.array(self._drift)

    def _step_drift(self, t_s: float) -> None:
        if self.attitude_drift_rad <= 0.0:
            return
        if self._drift_t is not None and t_s > self._drift_t:
            a = math.exp(-(t_s - self._drift_t) / self.attitude_drift_time_s)
            scale = self.attitude_drift_rad * math.sqrt(1.0 - a * a)
            d0, d1, d2 = self._drift
            n0, n1, n2 = self._rng.standard_normal(3).tolist()
            self._drift = [a * d0 + scale * n0, a * d1 + scale * n1, a * d2 + scale * n2]
        self._drift_t = t_s

    def measure(
        self,
        t_s: float,
        position_m: Sequence[float] | np.ndarray,
        attitude_rad: Sequence[float] | np.ndarray,
        velocity_m_s: Sequence[float] | np.ndarray,
        body_rate_rad_s: Sequence[float] | np.ndarray,
    ) -> PoseSample:
        """(position, attitude, velocity, body rate) as measured at time t_s [s]."""
        pos, att, vel, rate = self.measure_floats(t_s, position_m, attitude_rad, velocity_m_s,
                                                  body_rate_rad_s)
        return np.array(pos), np.array(att), np.array(vel), np.array(rate)

    def measure_floats(
        self,
        t_s: float,
        position_m: Sequence[float] | np.ndarray,
        attitude_rad: Sequence[float] | np.ndarray,
        velocity_m_s: Sequence[float] | np.ndarray,
        body_rate_rad_s: Sequence[float] | np.ndarray,
    ) -> PoseFloats:
        """:meth:`measure` with 3-tuples of floats out (the same values)."""
        std_p, std_a, std_v, std_r = self.noise_std
        o_p, o_a, o_v, o_r = self._noise_at
        # one draw for every noisy channel: the same numbers as one draw of 3 per channel
        noise = self._rng.standard_normal(self._draws).tolist() if self._draws else []
        pos = _noisy(position_m, std_p, noise, o_p)
        att = _noisy(attitude_rad, std_a, noise, o_a)
        vel = _noisy(velocity_m_s, std_v, noise, o_v)
        rate = _noisy(body_rate_rad_s, std_r, noise, o_r)
        self._step_drift(t_s)
        if self.attitude_drift_rad > 0.0:
            d = self._drift
            att = (att[0] + d[0], att[1] + d[1], att[2] + d[2])
        bias = self._rate_bias
        if bias is not None:
            rate = (rate[0] + bias[0], rate[1] + bias[1], rate[2] + bias[2])
        if not self._split:
            return self._delay.push(t_s, (pos, att, vel, rate))
        pos, _, vel, _ = self._delay.push(t_s, (pos, att, vel, rate))
        return pos, self._attitude_delay.push(t_s, att), vel, self._rate_delay.push(t_s, rate)


def _noisy(value: Sequence[float] | np.ndarray, std: float, noise: list[float], at: int) -> Vec3:
    """A 3-vector as floats, plus ``std`` times ``noise[at:at + 3]`` when std > 0."""
    v0, v1, v2 = value
    if std > 0.0:
        return (float(v0) + std * noise[at], float(v1) + std * noise[at + 1], float(v2) + std * noise[at + 2])
    return (float(v0), float(v1), float(v2))


def _draw_offsets(stds: Sequence[float]) -> tuple[int, tuple[int, ...]]:
    """Draws per sample (3 per channel with noise) and each channel's first index."""
    offsets = []
    n = 0
    for std in stds:
        offsets.append(n)
        if std > 0.0:
            n += 3
    return n, tuple(offsets)


def build_sensor_models(settings: Any, seed: int) -> dict[str, Any]:
    """The three sensor models from a settings object (``companion.profiles.profile.SensorsCfg`` or
    anything with the same attributes), as SimWorld keyword arguments: ``force_model``,
    ``pose_model``, ``encoder_model``. ``settings.enabled`` false: exact pass-throughs.
    Seeds: ``seed + 11`` (force), ``+ 12`` (pose), ``+ 13`` (encoders)."""
    s = settings
    if not s.enabled:
        return {"force_model": ForceSensorModel(), "pose_model": PoseSensorModel(),
                "encoder_model": JointEncoderModel()}
    return {
        "force_model": ForceSensorModel(s.force_noise_n, s.force_bias_n, s.force_resolution_n,
                                        s.force_delay_s, seed=seed + 11),
        "pose_model": PoseSensorModel(
            s.position_noise_m, s.attitude_noise_rad, s.pose_delay_s, seed=seed + 12,
            velocity_noise_m_s=s.velocity_noise_m_s, rate_noise_rad_s=s.rate_noise_rad_s,
            attitude_delay_s=s.attitude_delay_s, attitude_drift_rad=s.attitude_drift_rad,
            attitude_drift_time_s=s.attitude_drift_time_s, rate_bias_rad_s=s.rate_bias_rad_s,
            rate_delay_s=s.rate_delay_s,
        ),
        "encoder_model": JointEncoderModel(s.joint_resolution_rad, s.joint_noise_rad, seed=seed + 13),
    }


class JointEncoderModel:
    """Joint encoders: Gaussian noise [rad] then quantisation to resolution_rad [rad].

    Rates get optional Gaussian noise velocity_noise_rad_s [rad/s]; otherwise exact.
    """

    def __init__(
        self,
        resolution_rad: float = 0.0,
        noise_rad: float = 0.0,
        seed: int = 0,
        velocity_noise_rad_s: float = 0.0,
    ) -> None:
        self.resolution_rad = float(resolution_rad)
        self.noise_rad = float(noise_rad)
        self.velocity_noise_rad_s = float(velocity_noise_rad_s)
        self._rng = np.random.default_rng(seed)

    def measure(
        self, q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Measured (q [rad], qd [rad/s])."""
        if len(q) == 3 and len(qd) == 3:
            q3, qd3 = self.measure_floats(q, qd)
            return np.array(q3), np.array(qd3)
        q_meas = np.array(q, dtype=float)
        qd_meas = np.array(qd, dtype=float)
        if self.noise_rad > 0.0:
            q_meas = q_meas + self.noise_rad * self._rng.standard_normal(q_meas.shape)
        if self.resolution_rad > 0.0:
            q_meas = np.round(q_meas / self.resolution_rad) * self.resolution_rad
        if self.velocity_noise_rad_s > 0.0:
            qd_meas = qd_meas + self.velocity_noise_rad_s * self._rng.standard_normal(
                qd_meas.shape
            )
        return q_meas, qd_meas

    def measure_floats(
        self, q: Sequence[float] | np.ndarray, qd: Sequence[float] | np.ndarray
    ) -> tuple[Vec3, Vec3]:
        """:meth:`measure` for three joints on floats: the same draws and values."""
        std_q, std_qd = self.noise_rad, self.velocity_noise_rad_s
        draws, (o_q, o_qd) = _draw_offsets((std_q, std_qd))
        noise = self._rng.standard_normal(draws).tolist() if draws else []
        q_meas = _noisy(q, std_q, noise, o_q)
        res = self.resolution_rad
        if res > 0.0:
            q_meas = (_rint(q_meas[0] / res) * res, _rint(q_meas[1] / res) * res,
                      _rint(q_meas[2] / res) * res)
        return q_meas, _noisy(qd, std_qd, noise, o_qd)


def _rint(v: float) -> float:
    """Round half to even keeping the sign of zero, as ``numpy.round`` (``rint``)."""
    if math.isfinite(v):
        return math.copysign(round(v), v)
    return v
