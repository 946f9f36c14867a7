"""Position-based impedance outer loop in discrete time (paper Eqs. 33-40).

Along the contact normal (x), Eq. 40 splits into two filters of the desired force
``f_d`` plus the wall position ``delta_t``:

    delta_r = delta_t + f_d / (l_t s + k_t) + f_d / (m s^2 + l s + k)        (Eq. 40)

and Eq. 34 filters the measured force ``f_t`` through the impedance,
``E = f_t / (m s^2 + l s + k)``. The inner loop's target is (Eq. 35, contact space)

    delta_d = delta_r - E = delta_t + f_d / (l_t s + k_t) + (f_d - f_t) / (m s^2 + l s + k).

At DC ``delta_r = delta_t + f_d / k_t + f_d / k`` (5.5 mm past the wall for 5 N with
Table 1, paper-notes item 7). Eq. 40's letters are read as ``l`` = impedance damping,
``l_t`` = target damping, ``l_Xi`` = desired force. The wall's own first-order response
to ``delta_t`` (last term of Eq. 40) is dropped: the wall does not move.

Both filters are discretised with the bilinear (Tustin) transform, which keeps the
fast target pole ``k_t / l_t = 1000 rad/s`` stable at any loop rate.

Force trim (an addition to the paper, off by default): at DC the loop above is a
proportional force loop, ``f_t - f_d = k_eq e_x`` with ``k_eq = k k_t / (k + k_t)`` (909 N/m
with Table 1), so a static tracking error ``e_x`` of the inner loop or a static error of
the wall distance stays a static force error (0.03 mm is 0.03 N). With a gain
``force_trim_gain_m_n_s`` = ``k_i`` > 0 the target also moves by

    delta_i = k_i integral (f_d - f_t) dt,   |delta_i| <= max_force_trim_m,

integrated only while ``|f_d - f_t| < force_trim_band_n`` (a residual, not a lost or
transient contact: a trim wound up while the tool is off the wall would drive it back
in with ``k_t`` times the trim), which removes a static force error. Its loop gain is
``k_i k_eq`` [1/s] at DC and ``k_i k_t`` above the impedance's slow corner (``k / l`` = 2 rad/s
with Table 1), so most of an error goes within a tenth of a second and the rest decays at
a slower rate (with Table 1 and ``k_i`` = 3.3 mm/(N s): ~1.2 /s; tests/test_impedance_trim.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class ImpedanceParams:
    """Impedance ``m`` [kg], ``l`` [N s/m], ``k`` [N/m]; target ``k_t`` [N/m], ``l_t`` [N s/m]."""

    mass_kg: float = 1.0
    damping_n_s_m: float = 500.0
    stiffness_n_m: float = 1000.0
    target_stiffness_n_m: float = 10_000.0
    target_damping_n_s_m: float = 10.0
    force_trim_gain_m_n_s: float = 0.0  # force trim k_i [m/(N s)] (0 = the paper's loop)
    max_force_trim_m: float = 0.0002  # its bound [m]
    force_trim_band_n: float = 0.5  # it integrates only while |force error| is below this [N]


class SecondOrderLag:
    """``y = u / (m s^2 + l s + k)`` by Tustin at a fixed period; returns y, y_dot, y_ddot."""

    def __init__(self, mass: float, damping: float, stiffness: float, dt: float) -> None:
        a = np.array([[0.0, 1.0], [-stiffness / mass, -damping / mass]])
        b = np.array([0.0, 1.0 / mass])
        eye = np.eye(2)
        left = np.linalg.inv(eye - 0.5 * dt * a)
        self._ad = (left @ (eye + 0.5 * dt * a)).tolist()
        self._bd = (left @ b * (0.5 * dt)).tolist()
        self._m, self._l, self._k = mass, damping, stiffness
        self.reset()

    def reset(self, u: float = 0.0) -> None:
        """Rest at the steady state of a constant input ``u``."""
        self.y = u / self._k
        self.y_dot = 0.0
        self._u_prev = u

    def step(self, u: float) -> tuple[float, float, float]:
        ad, bd = self._ad, self._bd
        us = u + self._u_prev
        y = ad[0][0] * self.y + ad[0][1] * self.y_dot + bd[0] * us
        yd = ad[1][0] * self.y + ad[1][1] * self.y_dot + bd[1] * us
        self.y, self.y_dot, self._u_prev = y, yd, u
        return y, yd, (u - self._l * yd - self._k * y) / self._m


class FirstOrderLag:
    """``y = u / (l s + k)`` by Tustin; returns y, y_dot and y_ddot (needs ``u_dot``)."""

    def __init__(self, damping: float, stiffness: float, dt: float) -> None:
        c = 0.5 * dt * stiffness / damping
        self._a = (1.0 - c) / (1.0 + c)
        self._b = 0.5 * dt / damping / (1.0 + c)
        self._l, self._k = damping, stiffness
        self.reset()

    def reset(self, u: float = 0.0) -> None:
        self.y = u / self._k
        self._u_prev = u

    def step(self, u: float, u_dot: float) -> tuple[float, float, float]:
        y = self._a * self.y + self._b * (u + self._u_prev)
        self.y, self._u_prev = y, u
        y_dot = (u - self._k * y) / self._l
        return y, y_dot, (u_dot - self._k * y_dot) / self._l


class ImpedanceOuterLoop:
    """Turns desired and measured contact force into the desired tool position along x."""

    def __init__(self, params: ImpedanceParams, dt: float) -> None:
        self.params = params
        self._target = FirstOrderLag(params.target_damping_n_s_m, params.target_stiffness_n_m, dt)
        self._impedance = SecondOrderLag(params.mass_kg, params.damping_n_s_m, params.stiffness_n_m, dt)
        self._trim_gain = params.force_trim_gain_m_n_s * dt  # [m/N] per step
        self.force_trim_m = 0.0

    def reset(self) -> None:
        """Start of contact: no force yet."""
        self._target.reset()
        self._impedance.reset()
        self.force_trim_m = 0.0

    def step(
        self, wall_x_m: float, force_desired_n: float, force_desired_rate_n_s: float,
        force_measured_n: float, target_stiffness_n_m: float | None = None,
    ) -> tuple[float, float, float]:
        """Desired tool x [m], x_dot [m/s], x_ddot [m/s^2] (Eq. 35, contact space).

        ``target_stiffness_n_m``: an estimate of the wall's stiffness to use for ``k_t``
        (the target filter's time constant ``l_t / k_t`` kept); None = the configured one.
        """
        y1, y1d, y1dd = self._target.step(force_desired_n, force_desired_rate_n_s)
        if target_stiffness_n_m is not None:
            scale = self.params.target_stiffness_n_m / target_stiffness_n_m
            y1, y1d, y1dd = y1 * scale, y1d * scale, y1dd * scale
        error = force_desired_n - force_measured_n
        e, ed, edd = self._impedance.step(error)
        if self._trim_gain and abs(error) < self.params.force_trim_band_n:
            bound = self.params.max_force_trim_m
            self.force_trim_m = min(bound, max(-bound, self.force_trim_m + self._trim_gain * error))
        return wall_x_m + y1 + e + self.force_trim_m, y1d + ed, y1dd + edd
