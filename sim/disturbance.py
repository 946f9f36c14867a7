"""Model uncertainty and external disturbances for the plant (seeded, deterministic).

The paper (Section 5.1) sets "a random disturbance within +-5 % of the nominal model" and
does not give the disturbance model (paper-notes erratum 10). Two pieces are provided:

* :func:`perturb_params`: a plant whose parameters differ from the controller's nominal
  model by a uniform random fraction (the +-5 % reading);
* :class:`BandLimitedDisturbance`: a smooth band-limited random signal (a sum of
  sinusoids), usable as force/torque disturbance. Being a deterministic function of time,
  every RK4 sub-step and any step size sees the same signal.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any, TypeVar

import numpy as np

__all__ = ["BandLimitedDisturbance", "perturb_params"]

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
