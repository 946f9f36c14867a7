"""Fixed-step explicit integrators for the simulated plant.

Every integrator holds the inputs constant over the step (they are closed over by the
derivative function) and is deterministic. Two flavours of the classical fourth-order
Runge-Kutta method are provided:

* :func:`rk4_step` for ``numpy`` state vectors (any dimension), and
* :func:`rk4_step_floats` for short states kept as Python float sequences, which is several
  times faster than ``numpy`` for the 6- to 13-element states of the arm and the quadrotor
  (small-array ``numpy`` calls cost about a microsecond each). The arm plant writes the
  same scheme out for its six states (``ArmPlant._rk4``, checked against this one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["FloatDerivative", "VectorDerivative", "rk4_step", "rk4_step_floats"]

VectorDerivative = Callable[[float, np.ndarray], np.ndarray]
"""Right-hand side ``f(t [s], x) -> dx/dt`` on ``numpy`` vectors."""

FloatDerivative = Callable[[float, Sequence[float]], Sequence[float]]
"""Right-hand side ``f(t [s], x) -> dx/dt`` on sequences of Python floats."""


def rk4_step(deriv: VectorDerivative, t: float, x: np.ndarray, dt: float) -> np.ndarray:
    """Advance ``x`` from time ``t`` [s] by one classical RK4 step of ``dt`` [s].

    ``deriv(t, x)`` returns dx/dt with the shape of ``x``. Returns a new array.
    """
    half = 0.5 * dt
    k1 = np.asarray(deriv(t, x), dtype=float)
    k2 = np.asarray(deriv(t + half, x + half * k1), dtype=float)
    k3 = np.asarray(deriv(t + half, x + half * k2), dtype=float)
    k4 = np.asarray(deriv(t + dt, x + dt * k3), dtype=float)
    return np.asarray(x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), dtype=float)


def rk4_step_floats(
    deriv: FloatDerivative, t: float, x: Sequence[float], dt: float
) -> list[float]:
    """Classical RK4 step of ``dt`` [s] from time ``t`` [s] on a sequence of floats.

    Same scheme as :func:`rk4_step`; returns the new state as a list of floats.
    """
    half = 0.5 * dt
    k1 = deriv(t, x)
    n = len(x)
    if len(k1) != n:
        raise ValueError(f"derivative of {len(k1)} components for a state of {n}")
    # the same length from every call of one derivative: zip without strict (hot path)
    k2 = deriv(t + half, [a + half * b for a, b in zip(x, k1, strict=False)])
    k3 = deriv(t + half, [a + half * b for a, b in zip(x, k2, strict=False)])
    k4 = deriv(t + dt, [a + dt * b for a, b in zip(x, k3, strict=False)])
    sixth = dt / 6.0
    return [
        a + sixth * (b1 + 2.0 * (b2 + b3) + b4)
        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
    ]
