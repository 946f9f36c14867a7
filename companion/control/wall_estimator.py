"""Slow estimate of the wall's position from the force error, for the impedance loop.

The position-based impedance of Eqs. 33-40 needs the wall position ``delta_t``. Its DC
law has no integral action: with the wall off by ``d`` metres from where the loop thinks
it is, the force settles off by ``k_s d`` with ``k_s = k k_t / (k + k_t)`` (909 N/m with
Table 1: 57 um of wall error is 0.05 N). Onboard the wall is only known from where the
tool met it (paper, Section 4.2.1: "the target position, where the flying robotic arm
comes into contact"), so this estimator integrates the force error into a correction

    offset_dot = rate * (F_d - F_t) / k_s

which removes the bias with time constant ``1 / rate``; it is kept well below the
impedance's slow pole (about 2 rad/s with Table 1) so the two do not fight. A positive
offset moves the believed wall further away (more force).

:class:`ContactWallTracker` finds a wall of unknown position and stiffness (recursive
least squares on force against tool position) for the impedance loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class WallPositionEstimator:
    """Integrates the contact force error [N] into a wall-position correction [m]."""

    def __init__(self, series_stiffness_n_m: float, rate_1_s: float, max_offset_m: float = 0.005) -> None:
        if series_stiffness_n_m <= 0.0:
            raise ValueError("series stiffness must be > 0 N/m")
        self.gain = rate_1_s / series_stiffness_n_m
        self.max_offset_m = max_offset_m
        self.offset_m = 0.0

    @staticmethod
    def series_stiffness(impedance_stiffness_n_m: float, wall_stiffness_n_m: float) -> float:
        """``k k_t / (k + k_t)`` [N/m]: how the settled force responds to a wall offset."""
        return impedance_stiffness_n_m * wall_stiffness_n_m / (impedance_stiffness_n_m + wall_stiffness_n_m)

    def reset(self) -> None:
        self.offset_m = 0.0

    def update(self, dt: float, force_desired_n: float, force_measured_n: float) -> float:
        """One step [s]; returns the offset [m], clamped to +-max_offset_m."""
        offset = self.offset_m + dt * self.gain * (force_desired_n - force_measured_n)
        self.offset_m = max(-self.max_offset_m, min(self.max_offset_m, offset))
        return self.offset_m


class PenetrationMonitor:
    """How far the tool is past the wall surface [m], for the contact limit.

    Until :meth:`touched` is called, against a surface given with each sample (the app
    passes the far end of the search for the wall); from then on, against the point where
    the tool touched: the tool's world x then, from the same pose estimate, minus the
    wall's deflection at the touch force (``F / wall_stiffness``). The touch point shares
    the pose estimate's slow errors with every later sample, so they drop out of the
    difference (measured against the wall assumed from one pose sample at the end of the
    approach, a pitch transient there showed as millimetres of penetration).
    """

    def __init__(self, wall_stiffness_n_m: float) -> None:
        if wall_stiffness_n_m <= 0.0:
            raise ValueError("wall stiffness must be > 0 N/m")
        self.wall_stiffness_n_m = wall_stiffness_n_m
        self.touch_x_m: float | None = None

    def reset(self) -> None:
        """Forget the touch point (a new contact phase)."""
        self.touch_x_m = None

    def touched(self, tool_world_x_m: float, force_n: float) -> float:
        """Record the touch; returns the wall surface's world x [m]."""
        self.touch_x_m = tool_world_x_m - max(0.0, force_n) / self.wall_stiffness_n_m
        return self.touch_x_m

    def update(self, tool_world_x_m: float, surface_before_touch_x_m: float) -> float:
        """Penetration [m] (negative: short of the surface) for one sample."""
        surface = self.touch_x_m if self.touch_x_m is not None else surface_before_touch_x_m
        return tool_world_x_m - surface


@dataclass(frozen=True, slots=True)
class WallTrackerConfig:
    """Settings of :class:`ContactWallTracker` (units in the names)."""

    assumed_stiffness_n_m: float = 10_000.0  # what the mission believes (Table 1 k_t)
    initial_stiffness_n_m: float = 100_000.0  # start high: safe on any softer wall (see class)
    min_stiffness_n_m: float = 300.0
    max_stiffness_n_m: float = 1e6
    touch_force_n: float = 0.2  # contact once the measured force reaches this
    search_speed_m_s: float = 0.005  # the believed wall advances while nothing is touched
    max_search_m: float = 0.02  # and at most this far beyond the assumed wall
    forgetting: float = 0.9995  # RLS forgetting factor per update (~2 s memory at 1 kHz)
    min_rate_n_s: float = 0.2  # identify the stiffness only while |dF_d/dt| exceeds this
    min_force_n: float = 0.5  # and the force exceeds this (off the nonlinear first touch)
    wall_bandwidth_hz: float = 30.0  # low-pass of the wall position x_tool - F / k_hat
    trim_rate_1_s: float = 1.0  # integral trim of the residual force error [1/s]
    max_trim_m: float = 0.001
    trim_band_n: float = 0.5


@dataclass(frozen=True, slots=True)
class WallEstimate:
    """The tracker's output for one tick."""

    wall_x_m: float  # wall position for the impedance loop (delta_t of Eq. 40) [m]
    stiffness_n_m: float  # k_hat, the impedance loop's target stiffness k_t [N/m]
    touched: bool


class ContactWallTracker:
    """Finds the wall the tool pushes on: its position and stiffness, online.

    Per arm tick :meth:`update` takes the period ``dt`` [s], the measured force ``F`` [N],
    the desired force ``F_d`` and its rate [N/s], and the tool position ``x`` [m] along
    the contact normal in the frame the impedance loop works in; it returns the wall
    position and stiffness the impedance loop (Eq. 40) should use.

    * Before the touch the believed wall is the assumed one; while a force is asked for
      and none is measured it advances at ``search_speed_m_s`` (a guarded move), so a wall
      further away than assumed is found.
    * Stiffness: recursive least squares with exponential forgetting (Ljung, *System
      Identification*, 2nd ed., 1999, Sec. 11.2; Astrom & Wittenmark, *Adaptive Control*,
      2nd ed., 1995, Sec. 2.2) on the contact model of Eq. 37 without its damper,
      ``F = k x - k x_w``: regressor ``phi = (x, -1)``, parameters ``theta = (k, k x_w)``.
      It updates only while the desired force changes (the ramp and release are the
      excitation; in a hold a moving wall would be read as a softer one) and above
      ``min_force_n``. This is the RLS estimator Erickson, Weber & Sharf compare for
      contact stiffness (IJRR 22(1), 2003).
    * Position: ``x_w = x - F / k_hat``, low-passed at ``wall_bandwidth_hz``, continuously
      (a moving wall is followed). With ``k_hat`` right it carries no tool motion back
      into the loop (``x - k (x - x_w) / k = x_w``); with ``k_hat`` too high the feedback
      is ``1 - k / k_hat`` in (0, 1): positive but below one, hence the high start value
      (too low, below ``k / 2``, would make it an unstable loop).
    * Trim: a bounded integral of the force error (``trim_rate_1_s / k_series``) removes
      what the estimates leave; only while ``|F_d - F| < trim_band_n`` and ``F_d`` is held.
    """

    def __init__(self, cfg: WallTrackerConfig, impedance_stiffness_n_m: float) -> None:
        self.cfg = cfg
        self.impedance_stiffness_n_m = impedance_stiffness_n_m
        self.reset(0.0)

    def reset(self, assumed_wall_x_m: float) -> None:
        """A new contact against a wall believed at ``assumed_wall_x_m``."""
        c = self.cfg
        self.assumed_x_m = assumed_wall_x_m
        self.search_m = 0.0
        self.touched = False
        self.stiffness_n_m = c.initial_stiffness_n_m
        self.wall_x_m = assumed_wall_x_m
        self.trim_m = 0.0
        self._x0 = assumed_wall_x_m  # regressor origin (the touch point once touched)
        self._theta = [c.initial_stiffness_n_m, 0.0]  # (k, k (x_w - x0))
        self._p = [[1e12, 0.0], [0.0, 100.0]]
        self._identified = False

    def _rls(self, x: float, force: float) -> None:
        lam = self.cfg.forgetting
        p = self._p
        phi0, phi1 = x - self._x0, -1.0
        p_phi0 = p[0][0] * phi0 + p[0][1] * phi1
        p_phi1 = p[1][0] * phi0 + p[1][1] * phi1
        denom = lam + phi0 * p_phi0 + phi1 * p_phi1
        g0, g1 = p_phi0 / denom, p_phi1 / denom
        err = force - (self._theta[0] * phi0 + self._theta[1] * phi1)
        self._theta[0] += g0 * err
        self._theta[1] += g1 * err
        # P = (P - g phi^T P) / lambda, kept symmetric
        p00 = (p[0][0] - g0 * p_phi0) / lam
        p01 = (p[0][1] - g0 * p_phi1) / lam
        p11 = (p[1][1] - g1 * p_phi1) / lam
        self._p = [[p00, p01], [p01, p11]]

    def update(self, dt: float, force_n: float, force_desired_n: float, force_desired_rate_n_s: float,
               tool_x_m: float) -> WallEstimate:
        """One tick (see the class docstring); returns the estimate for the impedance loop."""
        c = self.cfg
        if not self.touched:
            if force_n >= c.touch_force_n:
                self.touched = True
                self.wall_x_m = tool_x_m - force_n / self.stiffness_n_m
                self._x0 = self.wall_x_m
            else:
                if force_desired_n > 0.0:
                    self.search_m = min(c.max_search_m, self.search_m + c.search_speed_m_s * dt)
                self.wall_x_m = self.assumed_x_m + self.search_m
                return WallEstimate(self.wall_x_m, self.stiffness_n_m, False)
        if force_n > c.min_force_n and abs(force_desired_rate_n_s) > c.min_rate_n_s:
            self._rls(tool_x_m, force_n)
            self._identified = True
            self.stiffness_n_m = min(c.max_stiffness_n_m, max(c.min_stiffness_n_m, self._theta[0]))
        if force_n > 0.0:
            measured = tool_x_m - force_n / self.stiffness_n_m
            a = 1.0 - math.exp(-2.0 * math.pi * c.wall_bandwidth_hz * dt)
            self.wall_x_m += a * (measured - self.wall_x_m)
        error = force_desired_n - force_n
        if (self._identified and abs(error) < c.trim_band_n and abs(force_desired_rate_n_s) <= c.min_rate_n_s
                and force_desired_n > c.min_force_n):
            k_series = WallPositionEstimator.series_stiffness(
                self.impedance_stiffness_n_m, self.stiffness_n_m)
            trim = self.trim_m + dt * c.trim_rate_1_s * error / k_series
            self.trim_m = max(-c.max_trim_m, min(c.max_trim_m, trim))
        return WallEstimate(self.wall_x_m + self.trim_m, self.stiffness_n_m, True)
