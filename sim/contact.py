"""Wall contact model (Fang & Mao 2024, Eq. 37, made one-sided: paper-notes erratum 8).

The wall is the plane x = x_wall; the tool approaches it from x < x_wall. With penetration
``pen = x - x_wall`` the normal force is the Kelvin-Voigt spring-damper of Eq. 37,
``N = k_t pen + l_t pen_dot`` for pen > 0, clamped at N >= 0 so that the wall never pulls
(a fast retreat would otherwise make the damper pull the tool back). Off the wall N = 0.

The wall may move along x (``motion_amplitude_m``, ``motion_hz``): its surface is
``x_wall + A sin(2 pi f t)`` at the time ``t_s`` of this value (:meth:`WallContact.at`
gives the wall at another time), and the damper acts on the relative velocity. The
controllers never see any of this (``plant.wall_*`` in the profile).

Optional Coulomb friction opposes the tangential sliding velocity with magnitude mu N,
regularised as ``mu N tanh(v_t / v_reg)`` so the force is smooth for the integrator.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["WallContact"]


@dataclass(frozen=True)
class WallContact:
    """Compliant wall at x = x_wall_m [m] (Eq. 37, one-sided).

    stiffness_n_m: k_t [N/m]; damping_n_s_m: l_t [N s/m]; friction_coeff: Coulomb mu [-];
    friction_reg_speed_m_s: sliding speed [m/s] over which friction is regularised.
    """

    x_wall_m: float
    stiffness_n_m: float = 10000.0
    damping_n_s_m: float = 10.0
    friction_coeff: float = 0.0
    friction_reg_speed_m_s: float = 1e-3
    motion_amplitude_m: float = 0.0
    motion_hz: float = 0.0
    t_s: float = 0.0

    @property
    def moving(self) -> bool:
        return self.motion_amplitude_m != 0.0 and self.motion_hz != 0.0

    @property
    def surface_m(self) -> float:
        """World (or base-frame) x of the surface at ``t_s`` [m]."""
        if not self.moving:
            return self.x_wall_m
        return self.x_wall_m + self.motion_amplitude_m * math.sin(2.0 * math.pi * self.motion_hz * self.t_s)

    @property
    def surface_velocity_m_s(self) -> float:
        """Velocity of the surface along x at ``t_s`` [m/s]."""
        if not self.moving:
            return 0.0
        w = 2.0 * math.pi * self.motion_hz
        return self.motion_amplitude_m * w * math.cos(w * self.t_s)

    def at(self, t_s: float) -> WallContact:
        """The same wall at time ``t_s`` [s] (itself when it does not move)."""
        return dataclasses.replace(self, t_s=t_s) if self.moving else self

    def penetration_m(self, x_m: float) -> float:
        """Penetration depth [m] (positive inside the wall) of a point at x_m [m]."""
        return x_m - self.surface_m

    def normal_force(self, x_m: float, x_dot_m_s: float) -> float:
        """Normal force magnitude [N] >= 0 on a point at x_m [m] moving at x_dot_m_s [m/s].

        Zero when not penetrating; never negative (the wall does not pull).
        """
        pen = x_m - self.surface_m
        if pen <= 0.0:
            return 0.0
        force = self.stiffness_n_m * pen + self.damping_n_s_m * (x_dot_m_s - self.surface_velocity_m_s)
        return force if force > 0.0 else 0.0

    def friction_force(self, normal_n: float, sliding_speed_m_s: float) -> float:
        """Regularised Coulomb friction [N] along a tangent with sliding speed [m/s]."""
        if normal_n <= 0.0 or self.friction_coeff == 0.0:
            return 0.0
        return -self.friction_coeff * normal_n * math.tanh(
            sliding_speed_m_s / self.friction_reg_speed_m_s
        )

    def force_on_tool(
        self, pos_xz: Sequence[float], vel_xz: Sequence[float]
    ) -> tuple[float, float]:
        """Force (fx, fz) [N] the wall applies to the tool at pos_xz [m], vel_xz [m/s].

        fx = -normal (pushes the tool back, along -x); fz is friction opposing sliding.
        """
        normal = self.normal_force(float(pos_xz[0]), float(vel_xz[0]))
        return -normal, self.friction_force(normal, float(vel_xz[1]))

    def force_on_tool_3d(
        self, pos_m: Sequence[float], vel_m_s: Sequence[float]
    ) -> tuple[float, float, float]:
        """Force (fx, fy, fz) [N] on a tool at pos_m [m], vel_m_s [m/s] (3-D, world frame).

        Friction opposes the tangential (y, z) velocity; same regularisation as in 2-D.
        """
        normal = self.normal_force(float(pos_m[0]), float(vel_m_s[0]))
        if normal == 0.0 or self.friction_coeff == 0.0:
            return -normal, 0.0, 0.0
        vy, vz = float(vel_m_s[1]), float(vel_m_s[2])
        speed = math.hypot(vy, vz)
        if speed == 0.0:
            return -normal, 0.0, 0.0
        magnitude = self.friction_force(normal, speed)  # <= 0: opposes the motion
        return -normal, magnitude * vy / speed, magnitude * vz / speed
