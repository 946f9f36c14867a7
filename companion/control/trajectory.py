"""Smooth reference trajectories: quintic (minimum-jerk) segments.

Not in the paper (it gives only start and end points, Section 5.2); a quintic has zero
velocity and acceleration at both ends, so no reference steps excite the loops.
"""

from __future__ import annotations

from dataclasses import dataclass


def quintic_blend(t: float, t0: float, duration: float) -> tuple[float, float, float]:
    """Normalised quintic ``b(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` and its time derivatives.

    Returns ``(b, b_dot, b_ddot)`` with ``tau = (t - t0) / duration`` clamped to [0, 1];
    derivatives in 1/s and 1/s^2.
    """
    if duration <= 0.0:
        return (1.0 if t >= t0 else 0.0), 0.0, 0.0
    tau = (t - t0) / duration
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    b = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    b_dot = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / duration
    b_ddot = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2) / (duration * duration)
    return b, b_dot, b_ddot


@dataclass(frozen=True, slots=True)
class QuinticSegment:
    """Move each coordinate from ``start`` to ``end`` between ``t0`` and ``t0 + duration``."""

    t0: float
    duration: float
    start: tuple[float, ...]
    end: tuple[float, ...]

    def sample(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """Position, velocity and acceleration at time ``t`` [s] (units of start/end)."""
        b, bd, bdd = quintic_blend(t, self.t0, self.duration)
        delta = [e - s for s, e in zip(self.start, self.end, strict=True)]
        pos = tuple(s + b * d for s, d in zip(self.start, delta, strict=True))
        return pos, tuple(bd * d for d in delta), tuple(bdd * d for d in delta)



@dataclass(frozen=True, slots=True)
class ViaSegment(QuinticSegment):
    """From ``start`` towards ``via`` over ``via_s`` (a quintic), and from ``fold_t0_s``
    after ``t0`` a second quintic adds ``end - via`` by ``t0 + duration``: the sum starts
    and ends at rest and does not stop at ``via`` when the two overlap (``fold_t0_s <
    via_s``). ``end``, ``t0`` and ``duration`` are those of the whole path."""

    via: tuple[float, ...] = ()
    via_s: float = 0.0
    fold_t0_s: float = 0.0

    def sample(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """Position, velocity and acceleration at time ``t`` [s] (units of start/end)."""
        a, ad, add = quintic_blend(t, self.t0, self.via_s)
        b, bd, bdd = quintic_blend(t, self.t0 + self.fold_t0_s, self.duration - self.fold_t0_s)
        first = [v - s for s, v in zip(self.start, self.via, strict=True)]
        second = [e - v for v, e in zip(self.via, self.end, strict=True)]
        pos = tuple(s + a * d1 + b * d2 for s, d1, d2 in zip(self.start, first, second, strict=True))
        vel = tuple(ad * d1 + bd * d2 for d1, d2 in zip(first, second, strict=True))
        acc = tuple(add * d1 + bdd * d2 for d1, d2 in zip(first, second, strict=True))
        return pos, vel, acc
