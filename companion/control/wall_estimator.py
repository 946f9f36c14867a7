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
"""

from __future__ import annotations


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
