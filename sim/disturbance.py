"""Model uncertainty and external disturbances for the plant (seeded, deterministic).

The paper (Section 5.1) sets "a random disturbance within +-5 % of the nominal model" and
does not give the disturbance model (paper-notes erratum 10). Two pieces are provided:

* :func:`perturb_params`: a plant whose parameters differ from the controller's nominal
  model by a uniform random fraction (the +-5 % reading);
* :class:`BandLimitedDisturbance`: a smooth band-limited random signal (a sum of
  sinusoids), usable as force/torque disturbance. Being a deterministic function of time,
  every RK4 sub-step and any step size sees the same signal;
* :class:`Wind`: mean wind plus Dryden-like turbulence, acting on the vehicle as
  quadratic aerodynamic drag on the air-relative velocity.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any, TypeVar

import numpy as np

__all__ = ["BandLimitedDisturbance", "Wind", "perturb_params"]

ParamsT = TypeVar("ParamsT")

_NEVER_PERTURBED = ("gravity_m_s2",)


def _scale(value: Any, fraction: float, rng: np.random.Generator) -> Any:
    """value * (1 + U(-fraction, fraction)) for positive floats; others unchanged."""
    if isinstance(value, bool) or not isinstance(value, float):
        return value
    factor = 1.0 + float(rng.uniform(-fraction, fraction))
    return value * factor if value > 0.0 else value


def perturb_params(
    params: ParamsT,
    fraction: float,
    rng: np.random.Generator,
    exclude: Iterable[str] = (),
) -> ParamsT:
    """Copy of a params dataclass with every positive float scaled by 1 + U(-f, f).

    Applies to float fields and to every float element of tuple fields; gravity and the
    field names in ``exclude`` are left unchanged, zero or negative values stay as they are.
    ``fraction`` is dimensionless (0.05 for +-5 %). One random draw per positive element,
    in field order, so a seeded ``rng`` gives a reproducible plant.
    """
    if not dataclasses.is_dataclass(params) or isinstance(params, type):
        raise TypeError(f"perturb_params needs a dataclass instance, got {type(params)!r}")
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"fraction must be in [0, 1), got {fraction}")
    skip = set(_NEVER_PERTURBED) | set(exclude)
    changes: dict[str, Any] = {}
    for field in dataclasses.fields(params):
        if field.name in skip:
            continue
        value = getattr(params, field.name)
        if isinstance(value, tuple):
            changes[field.name] = tuple(_scale(v, fraction, rng) for v in value)
        else:
            changes[field.name] = _scale(value, fraction, rng)
    return dataclasses.replace(params, **changes)


class BandLimitedDisturbance:
    """Smooth random signal with one channel per amplitude, band-limited to bandwidth_hz.

    Each channel is ``sum_i a_i sin(2 pi f_i t + phi_i)`` with ``components`` frequencies
    drawn one per equal sub-band of (0, bandwidth_hz] (stratified, so the band is covered),
    uniform random phases and random weights normalised so that the channel's RMS
    ``sqrt(sum a_i^2 / 2)`` equals its amplitude (units of the amplitude, e.g. N or N m).
    """

    def __init__(
        self,
        amplitude: Sequence[float],
        bandwidth_hz: float,
        seed: int,
        components: int = 12,
    ) -> None:
        if bandwidth_hz <= 0.0:
            raise ValueError(f"bandwidth_hz must be > 0, got {bandwidth_hz}")
        if components < 1:
            raise ValueError(f"components must be >= 1, got {components}")
        self.amplitude = np.asarray(amplitude, dtype=float).reshape(-1)
        self.bandwidth_hz = float(bandwidth_hz)
        self.components = int(components)
        rng = np.random.default_rng(seed)
        channels = self.amplitude.size
        # One frequency per sub-band ((i + u) / N] * B with u in (0, 1]: all in (0, B].
        offsets = 1.0 - rng.uniform(0.0, 1.0, size=(channels, components))
        bins = np.arange(components)[None, :]
        self.frequencies_hz = (bins + offsets) / components * self.bandwidth_hz
        self.phases_rad = rng.uniform(0.0, 2.0 * math.pi, size=(channels, components))
        weights = rng.uniform(0.5, 1.0, size=(channels, components))
        rms = np.sqrt(0.5 * np.sum(weights**2, axis=1, keepdims=True))
        self.weights = weights / rms * self.amplitude[:, None]
        self._omega = 2.0 * math.pi * self.frequencies_hz

    def values(self, t_s: np.ndarray) -> np.ndarray:
        """The signal at every time of ``t_s`` [s]: shape (len(t_s), channels); one numpy call."""
        t = np.asarray(t_s, dtype=float)[:, None, None]
        phase = self._omega[None] * t + self.phases_rad[None]
        return np.asarray(np.sum(self.weights[None] * np.sin(phase), axis=2))

    def value(self, t_s: float) -> np.ndarray:
        """Disturbance at time t_s [s], one value per channel (units of the amplitude)."""
        return np.asarray(
            np.sum(self.weights * np.sin(self._omega * t_s + self.phases_rad), axis=1)
        )


class Wind:
    """Mean wind + turbulence, and the drag force it puts on the vehicle (world frame).

    Air velocity ``w(t) = mean + g(t)`` [m/s]; ``g`` per axis is a sum of ``components``
    sinusoids whose amplitudes follow the Dryden longitudinal spectrum
    ``Phi(w) ~ sigma^2 (2 L / (pi V)) / (1 + (L w / V)^2)`` (MIL-HDBK-1797 form, first
    order in frequency) with ``L / V = correlation_time_s``, log-spaced from
    ``1 / (100 T)`` to 5 Hz, scaled so its RMS is ``turbulence_m_s`` horizontally and
    ``vertical_ratio`` of it vertically (near the ground the vertical gusts are about half
    the horizontal, sigma_w ~ 0.5 sigma_u at a few metres). Deterministic in time (seeded),
    so every step size sees the same gusts.

    Force (Eq. W1): ``F = k |w - v| (w - v)`` [N] with ``k = drag_coefficient_n_s2_m2``
    (0.5 rho Cd A; the default 0.06 N s^2/m^2 is Cd A ~ 0.1 m^2 at sea level: 3 m/s of wind
    pushes 0.54 N, the vehicle leans ~1.4 deg into it).
    """

    def __init__(self, mean_m_s: Sequence[float] = (0.0, 0.0, 0.0), turbulence_m_s: float = 0.0, *,
                 correlation_time_s: float = 2.0, vertical_ratio: float = 0.5,
                 drag_coefficient_n_s2_m2: float = 0.06, seed: int = 0, components: int = 40) -> None:
        if turbulence_m_s < 0.0 or correlation_time_s <= 0.0 or drag_coefficient_n_s2_m2 < 0.0:
            raise ValueError("turbulence_m_s >= 0, correlation_time_s > 0 and drag >= 0 required")
        self.mean_m_s = np.asarray(mean_m_s, dtype=float).reshape(3)
        self.turbulence_m_s = float(turbulence_m_s)
        self.k = float(drag_coefficient_n_s2_m2)
        rng = np.random.default_rng(seed)
        f = np.geomspace(1.0 / (100.0 * correlation_time_s), 5.0, components)
        df = np.gradient(f)
        omega = 2.0 * math.pi * f
        psd = 1.0 / (1.0 + (correlation_time_s * omega) ** 2)
        amp = np.sqrt(psd * df)
        amp = amp / math.sqrt(0.5 * float(np.sum(amp**2)))  # unit RMS
        sigma = np.array([1.0, 1.0, vertical_ratio]) * self.turbulence_m_s
        self._omega = omega
        self._amp = sigma[:, None] * amp[None, :]
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(3, components))

    @property
    def active(self) -> bool:
        return bool(np.any(self.mean_m_s != 0.0)) or self.turbulence_m_s > 0.0

    def air_velocity(self, t_s: float) -> np.ndarray:
        """Wind velocity [m/s] (world) at time ``t_s`` [s]."""
        gust = np.sum(self._amp * np.sin(self._omega * t_s + self._phase), axis=1)
        return np.asarray(self.mean_m_s + gust)

    def force(self, t_s: float, velocity_m_s: Sequence[float] | np.ndarray) -> np.ndarray:
        """Drag force [N] (world) on a vehicle moving at ``velocity_m_s`` (Eq. W1)."""
        rel = self.air_velocity(t_s) - np.asarray(velocity_m_s, dtype=float)
        return np.asarray(self.k * float(np.linalg.norm(rel)) * rel)
