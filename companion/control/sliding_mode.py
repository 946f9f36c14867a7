"""Nonsingular (global) fast terminal sliding mode: surface, reaching law, robust term.

Paper: Fang & Mao, Sensors 2024, 24, 2556, Eqs. 14-19 (platform) and 42-49 (arm).

Sign convention used everywhere in ``companion.control``: the error is
``e = actual - desired`` (the paper's Eq. 13). The paper's arm uses the opposite error
``vartheta = eta_d - eta`` (Eq. 41) and so its sliding variable is ``r = -s``; its control
``F = Delta_hat + K(r)`` (Eq. 49) is the same law as ``F = Delta_hat - K(s)`` here.

Readings taken (the README's "Readings of the paper"):

* Eqs. 16, 17, 19, 23, 43: the spurious ``sgn(e)`` factor is dropped,
  ``d/dt(|e|^p sgn e) = p |e|^(p-1) e_dot`` (erratum 3).
* The power term ``|e|^p sgn(e)`` with ``p = mu1/nu1 < 1`` has an unbounded slope at
  ``e = 0`` (erratum 2); :func:`sig_power` continues it inside ``|e| < eps`` with the odd
  cubic that matches value and slope at ``eps`` (C1), so the surface is nonsingular.
* Eq. 18 / 49: the second reaching term uses the exponent ``nu2 > 1`` (erratum 6) and the
  Table 1 pairs ``3, 5`` are read as ``mu2 = 3/5``, ``nu2 = 5/3`` (erratum 1).
* ``sgn(s)`` in the robust term may be replaced by a boundary layer ``sat(s / phi)``.
  The fractional reaching powers get the same cubic continuation inside ``eps``: in
  discrete time the slope ``dK/ds`` times the control period must stay below ~1, or the
  law chatters (paper-notes: "Step size matters").
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def sig_power(x: float, p: float, eps: float) -> float:
    """Regularised ``|x|^p sgn(x)``; for ``p < 1`` a C1 odd cubic inside ``|x| < eps``.

    Outside ``eps`` (and for every ``p >= 1`` or ``eps == 0``) it is exact.
    """
    ax = abs(x)
    if p >= 1.0 or ax >= eps:
        return math.copysign(ax**p, x) if ax > 0.0 else 0.0
    # a x + b x^3 with a eps + b eps^3 = eps^p and a + 3 b eps^2 = p eps^(p-1)
    a = 0.5 * (3.0 - p) * eps ** (p - 1.0)
    b = 0.5 * (p - 1.0) * eps ** (p - 3.0)
    return x * (a + b * x * x)


def sig_power_slope(x: float, p: float, eps: float) -> float:
    """Derivative of :func:`sig_power` with respect to ``x``; bounded for every ``x``."""
    ax = abs(x)
    if p >= 1.0:
        return p * ax ** (p - 1.0) if ax > 0.0 or p == 1.0 else 0.0
    if ax >= eps:
        return p * ax ** (p - 1.0)
    a = 0.5 * (3.0 - p) * eps ** (p - 1.0)
    b = 0.5 * (p - 1.0) * eps ** (p - 3.0)
    return a + 3.0 * b * x * x


def switching(s: float, boundary_layer: float) -> float:
    """``sgn(s)`` (Eq. 15) when ``boundary_layer == 0``, else ``sat(s / boundary_layer)``."""
    if boundary_layer <= 0.0:
        return 0.0 if s == 0.0 else math.copysign(1.0, s)
    v = s / boundary_layer
    return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)


@dataclass(frozen=True, slots=True)
class SurfaceGains:
    """Sliding surface ``s = e_dot + alpha1 e + beta1 sig(e)^power`` (Eq. 14 / 42).

    ``alpha1`` [1/s], ``beta1`` [unit^(1-power)/s], ``power = mu1/nu1`` in (0, 1),
    ``eps`` the regularisation radius in the unit of ``e``.
    """

    alpha1: float
    beta1: float
    power: float = 0.6
    eps: float = 1e-3


@dataclass(frozen=True, slots=True)
class ReachingGains:
    """Fast reaching law ``K(s) = alpha2 sig(s)^mu2 + beta2 sig(s)^nu2 + D sat(s/phi)``.

    Eq. 18 (platform) / Eq. 49 (arm, ``lambda2, rho2, zeta2``), with the robust term
    ``D`` of Eq. 19 (``D_z``) / Eq. 49 (``D_eta + Y_eta``). ``eps`` regularises the
    fractional power near ``s = 0``; ``boundary_layer`` is ``phi`` (0 = plain sgn).
    """

    alpha2: float
    beta2: float
    mu2: float = 0.6
    nu2: float = 5.0 / 3.0
    eps: float = 1e-3
    robust: float = 0.0
    boundary_layer: float = 0.0


def surface(e: float, e_dot: float, g: SurfaceGains) -> float:
    """Sliding variable ``s`` of Eq. 14 / 42 (unit of ``e`` per second)."""
    return e_dot + g.alpha1 * e + g.beta1 * sig_power(e, g.power, g.eps)


def surface_rate_term(e: float, e_dot: float, g: SurfaceGains) -> float:
    """``alpha1 e_dot + beta1 power |e|^(power-1) e_dot`` of Eq. 16 (erratum 3 applied)."""
    return (g.alpha1 + g.beta1 * sig_power_slope(e, g.power, g.eps)) * e_dot


def reaching(s: float, g: ReachingGains) -> float:
    """Reaching law plus robust term ``K(s)`` of Eqs. 18-19 / 49 (unit of ``s`` per second)."""
    return (
        g.alpha2 * sig_power(s, g.mu2, g.eps)
        + g.beta2 * sig_power(s, g.nu2, g.eps)
        + g.robust * switching(s, g.boundary_layer)
    )


def ngftsmc_acceleration(
    e: float, e_dot: float, desired_acc: float, surface_gains: SurfaceGains,
    reaching_gains: ReachingGains,
) -> tuple[float, float]:
    """Commanded acceleration of one second-order channel and its sliding variable.

    From Eqs. 17-19 with the model factored out: the caller maps the returned
    acceleration ``a = x_dd_desired - (alpha1 + beta1 p |e|^(p-1)) e_dot - K(s)`` through
    its own input gain (``u1 = m (a + g) / (cos phi cos theta)`` for altitude, Eq. 19).
    Returns ``(a, s)``.
    """
    s = surface(e, e_dot, surface_gains)
    a = desired_acc - surface_rate_term(e, e_dot, surface_gains) - reaching(s, reaching_gains)
    return a, s


def axis_terms(
    e: float, e_dot: float, ref_vel: float, ref_acc: float, g: SurfaceGains, r: ReachingGains,
) -> tuple[float, float, float, float]:
    """One channel's ``(s, x_r_dot, x_r_ddot, K(s))`` in one call (the 1 kHz hot path).

    ``s`` of Eq. 14 / 42, the reference velocity ``x_d_dot - alpha1 e - beta1 sig(e)^p`` and
    acceleration ``x_d_ddot - (alpha1 + beta1 p |e|^(p-1)) e_dot`` of Eq. 44 (erratum 5),
    and the reaching law ``K(s)`` of Eq. 18 / 49: the same values as :func:`surface`,
    :func:`surface_rate_term` and :func:`reaching` give one by one.
    """
    pos_term = g.alpha1 * e + g.beta1 * sig_power(e, g.power, g.eps)
    s = e_dot + pos_term
    slope = g.alpha1 + g.beta1 * sig_power_slope(e, g.power, g.eps)
    k = r.alpha2 * sig_power(s, r.mu2, r.eps) + r.beta2 * sig_power(s, r.nu2, r.eps)
    if r.robust != 0.0:
        k += r.robust * switching(s, r.boundary_layer)
    return s, ref_vel - pos_term, ref_acc - slope * e_dot, k


class AxisLaw:
    """One channel's :func:`axis_terms` with its gain-only constants worked out once.

    :meth:`terms` returns exactly (bit for bit) what ``axis_terms(e, e_dot, ref_vel,
    ref_acc, surface, reaching)`` returns: the same floating-point operations in the same
    order, with :func:`sig_power`, :func:`sig_power_slope` and :func:`switching` written
    in line and the cubic coefficients of the regularisation precomputed. The arm runs
    three of these per 1 kHz step and the platform six per 500 Hz step, where the calls
    cost more than the arithmetic. Gains outside the paper's ranges (``power < 1``,
    ``mu2 < 1 <= nu2``) fall back to :func:`axis_terms` itself.
    """

    __slots__ = (
        "_alpha1", "_alpha2", "_beta1", "_beta2", "_boundary_layer", "_cubic_a", "_cubic_b",
        "_cubic_b3", "_eps", "_eps_s", "_general", "_mu2", "_nu2", "_p", "_p_minus_1",
        "_reach_a", "_reach_b", "_robust", "reaching", "surface",
    )

    def __init__(self, surface: SurfaceGains, reaching: ReachingGains) -> None:
        self.surface = surface
        self.reaching = reaching
        self._general = not (surface.power < 1.0 and reaching.mu2 < 1.0 <= reaching.nu2)
        p, eps = surface.power, surface.eps
        self._alpha1, self._beta1 = surface.alpha1, surface.beta1
        self._p, self._p_minus_1, self._eps = p, p - 1.0, eps
        # the odd cubic a x + b x^3 inside |e| < eps (see sig_power); only used when p < 1
        self._cubic_a = 0.5 * (3.0 - p) * eps ** (p - 1.0) if eps > 0.0 else 0.0
        self._cubic_b = 0.5 * (p - 1.0) * eps ** (p - 3.0) if eps > 0.0 else 0.0
        self._cubic_b3 = 3.0 * self._cubic_b
        mu2, eps_s = reaching.mu2, reaching.eps
        self._alpha2, self._beta2 = reaching.alpha2, reaching.beta2
        self._mu2, self._nu2, self._eps_s = mu2, reaching.nu2, eps_s
        self._reach_a = 0.5 * (3.0 - mu2) * eps_s ** (mu2 - 1.0) if eps_s > 0.0 else 0.0
        self._reach_b = 0.5 * (mu2 - 1.0) * eps_s ** (mu2 - 3.0) if eps_s > 0.0 else 0.0
        self._robust, self._boundary_layer = reaching.robust, reaching.boundary_layer

    def terms(
        self, e: float, e_dot: float, ref_vel: float, ref_acc: float,
    ) -> tuple[float, float, float, float]:
        """``(s, x_r_dot, x_r_ddot, K(s))`` of Eqs. 14 / 42, 44 and 18 / 49, as :func:`axis_terms`."""
        if self._general:
            return axis_terms(e, e_dot, ref_vel, ref_acc, self.surface, self.reaching)
        # sig(e)^p and its slope: exact outside eps, the C1 cubic inside (and for NaN)
        ae = abs(e)
        if ae >= self._eps:
            if ae > 0.0:
                power = ae ** self._p
                sig_e = power if e > 0.0 else -power
            else:  # eps == 0 and e == 0
                sig_e = 0.0
            slope_e = self._p * ae ** self._p_minus_1
        else:
            a, b = self._cubic_a, self._cubic_b
            sig_e = e * (a + b * e * e)
            slope_e = a + self._cubic_b3 * e * e
        pos_term = self._alpha1 * e + self._beta1 * sig_e
        s = e_dot + pos_term
        slope = self._alpha1 + self._beta1 * slope_e
        # K(s): alpha2 sig(s)^mu2 (mu2 < 1, regularised) + beta2 sig(s)^nu2 (nu2 >= 1, exact)
        a_s = abs(s)
        if a_s >= self._eps_s:
            if a_s > 0.0:
                power = a_s ** self._mu2
                sig_mu = power if s > 0.0 else -power
            else:
                sig_mu = 0.0
        else:
            sig_mu = s * (self._reach_a + self._reach_b * s * s)
        if a_s > 0.0:
            power = a_s ** self._nu2
            sig_nu = power if s > 0.0 else -power
        else:
            sig_nu = 0.0
        k = self._alpha2 * sig_mu + self._beta2 * sig_nu
        robust = self._robust
        if robust != 0.0:
            layer = self._boundary_layer
            if layer <= 0.0:
                k += robust * (0.0 if s == 0.0 else math.copysign(1.0, s))
            else:
                v = s / layer
                k += robust * (1.0 if v > 1.0 else (-1.0 if v < -1.0 else v))
        return s, ref_vel - pos_term, ref_acc - slope * e_dot, k

