"""Planar 3-link arm plant (Fang & Mao 2024, Section 3.2, Eq. 5), derived by Lagrange.

Geometry (docs/conventions.md): joint angles q_i are relative; the absolute angles
``theta_i = q_1 + ... + q_i`` are measured from the downward vertical (-z of the base
frame), positive towards +x (the wall). Links are uniform rods (mass m_i, length l_i, centre
of mass at mid-length, inertia m_i l_i^2 / 12 about it); an optional tool is a point mass
at the end effector. Forward kinematics: ``x = sum l_i sin(theta_i)``,
``z = -sum l_i cos(theta_i)``, tool angle ``theta_3``.

Derivation. In the absolute angles the kinetic energy is ``T = 1/2 w^T M_abs(theta) w``
with ``M_abs[a, b] = mu_ab cos(theta_a - theta_b)`` and

* ``mu_aa = l_a^2 (m_a / 3 + M_a)``,
* ``mu_ab = l_a l_b (m_b / 2 + M_b)`` for a < b,

where ``M_a`` is the mass carried beyond link a (later links and the tool). The potential
is ``V = -sum_a gamma_a (g_x sin(theta_a) - g_z cos(theta_a))`` with
``gamma_a = l_a (m_a / 2 + M_a)``. The Christoffel symbols give
``C_abs[a, b] = mu_ab sin(theta_a - theta_b) w_b`` (so ``M_abs_dot - 2 C_abs`` is skew).
Since ``theta = S q`` with S the lower-triangular matrix of ones (a constant linear map),
the joint-space terms of Eq. 5 are ``B = S^T M_abs S``, ``H = S^T C_abs S``,
``V = S^T G_abs``, and generalised forces map back by ``Q_abs = S^{-T} tau``, i.e.
``Q_abs[a] = tau[a] - tau[a+1]``.

Sign of the disturbance: Eq. 5 writes ``B q_dd + H q_d + V + T_c + T_d = T``; here the
disturbance argument is a physical external joint torque that adds to the applied torque
(the paper's ``-T_d``). The contact torque is ``-T_c = J^T F`` with F the wall force on the
tool. Joint damping ``-d_i q_dot_i`` acts at each joint.

The plant integrates with RK4 on plain floats (inputs held over the step; the scheme of
``rk4_step_floats`` written out for the six states); the contact force is evaluated inside
every derivative evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.sim.contact import WallContact

__all__ = [
    "ArmParams",
    "ArmPlant",
    "coriolis_matrix",
    "forward_kinematics",
    "gravity_torque",
    "jacobian",
    "mass_matrix",
    "potential_energy",
]


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the 3-link arm (Section 5.1 defaults).

    link_masses_kg [kg], link_lengths_m [m], tool_mass_kg: point mass at the end effector
    [kg], joint_damping_nm_s: viscous damping per joint [N m s/rad], gravity_m_s2 [m/s^2].
    """

    link_masses_kg: tuple[float, float, float] = (0.26, 0.26, 0.18)
    link_lengths_m: tuple[float, float, float] = (0.25, 0.25, 0.4)
    tool_mass_kg: float = 0.0
    joint_damping_nm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gravity_m_s2: float = 9.8


@dataclass(frozen=True)
class _ArmCoefficients:
    """Constant inertial coefficients mu_ab [kg m^2] and gamma_a [kg m] of the derivation."""

    mu00: float
    mu11: float
    mu22: float
    mu01: float
    mu02: float
    mu12: float
    gamma: tuple[float, float, float]

    @staticmethod
    def of(params: ArmParams) -> _ArmCoefficients:
        m = [float(v) for v in params.link_masses_kg]
        length = [float(v) for v in params.link_lengths_m]
        tool = float(params.tool_mass_kg)
        beyond = [m[1] + m[2] + tool, m[2] + tool, tool]
        gamma = tuple(length[a] * (0.5 * m[a] + beyond[a]) for a in range(3))
        return _ArmCoefficients(
            mu00=length[0] ** 2 * (m[0] / 3.0 + beyond[0]),
            mu11=length[1] ** 2 * (m[1] / 3.0 + beyond[1]),
            mu22=length[2] ** 2 * (m[2] / 3.0 + beyond[2]),
            mu01=length[0] * length[1] * (0.5 * m[1] + beyond[1]),
            mu02=length[0] * length[2] * (0.5 * m[2] + beyond[2]),
            mu12=length[1] * length[2] * (0.5 * m[2] + beyond[2]),
            gamma=(gamma[0], gamma[1], gamma[2]),
        )

    def mu(self) -> np.ndarray:
        """Symmetric matrix of the mu_ab coefficients [kg m^2]."""
        return np.array(
            [
                [self.mu00, self.mu01, self.mu02],
                [self.mu01, self.mu11, self.mu12],
                [self.mu02, self.mu12, self.mu22],
            ]
        )


_S = np.tril(np.ones((3, 3)))  # theta = S q


def _absolute(values: Sequence[float]) -> np.ndarray:
    return np.cumsum(np.asarray(values, dtype=float))


def _default_gravity(params: ArmParams, gravity_xz: Sequence[float] | None) -> np.ndarray:
    if gravity_xz is None:
        return np.array([0.0, -params.gravity_m_s2])
    return np.asarray(gravity_xz, dtype=float)


# --------------------------------------------------------------------------------------
# Model functions (numpy; for tests, controllers' reference and analysis)
# --------------------------------------------------------------------------------------


def mass_matrix(params: ArmParams, q: Sequence[float]) -> np.ndarray:
    """Joint-space inertia matrix B(q) of Eq. 5 [kg m^2], 3x3 symmetric positive definite."""
    coeff = _ArmCoefficients.of(params)
    theta = _absolute(q)
    m_abs = coeff.mu() * np.cos(theta[:, None] - theta[None, :])
    return np.asarray(_S.T @ m_abs @ _S)


def coriolis_matrix(params: ArmParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """Coriolis/centrifugal matrix H(q, qd) of Eq. 5 [kg m^2/s], Christoffel form.

    ``B_dot - 2 H`` is skew-symmetric.
    """
    coeff = _ArmCoefficients.of(params)
    theta = _absolute(q)
    omega = _absolute(qd)
    c_abs = coeff.mu() * np.sin(theta[:, None] - theta[None, :]) * omega[None, :]
    return np.asarray(_S.T @ c_abs @ _S)


def gravity_torque(
    params: ArmParams, q: Sequence[float], gravity_xz: Sequence[float] | None = None
) -> np.ndarray:
    """Gravity term V(q) of Eq. 5 [N m] (= dV/dq); gravity_xz [m/s^2] defaults to (0, -g).

    It is the joint torque that holds the arm still against gravity.
    """
    coeff = _ArmCoefficients.of(params)
    gx, gz = _default_gravity(params, gravity_xz)
    theta = _absolute(q)
    g_abs = -np.asarray(coeff.gamma) * (gx * np.cos(theta) + gz * np.sin(theta))
    return np.asarray(_S.T @ g_abs)


def potential_energy(
    params: ArmParams, q: Sequence[float], gravity_xz: Sequence[float] | None = None
) -> float:
    """Gravitational potential energy [J] relative to the base joint height."""
    coeff = _ArmCoefficients.of(params)
    gx, gz = _default_gravity(params, gravity_xz)
    theta = _absolute(q)
    return float(-np.dot(coeff.gamma, gx * np.sin(theta) - gz * np.cos(theta)))


def forward_kinematics(params: ArmParams, q: Sequence[float]) -> tuple[float, float, float]:
    """End-effector pose (x [m], z [m], tool angle theta_3 [rad]) in the arm base frame."""
    t1 = float(q[0])
    t2 = t1 + float(q[1])
    t3 = t2 + float(q[2])
    l1, l2, l3 = (float(v) for v in params.link_lengths_m)
    x = l1 * math.sin(t1) + l2 * math.sin(t2) + l3 * math.sin(t3)
    z = -(l1 * math.cos(t1) + l2 * math.cos(t2) + l3 * math.cos(t3))
    return x, z, t3


def jacobian(params: ArmParams, q: Sequence[float]) -> np.ndarray:
    """Task Jacobian d(x, z, theta_3)/dq (3x3; x, z in m, angle in rad); det = l1 l2 sin q2."""
    theta = _absolute(q)
    lengths = np.asarray(params.link_lengths_m, dtype=float)
    dx_dtheta = lengths * np.cos(theta)
    dz_dtheta = lengths * np.sin(theta)
    # d/dq_j = sum over a >= j of d/dtheta_a (reverse cumulative sum).
    return np.array(
        [
            np.cumsum(dx_dtheta[::-1])[::-1],
            np.cumsum(dz_dtheta[::-1])[::-1],
            np.ones(3),
        ]
    )


# --------------------------------------------------------------------------------------
# Plant
# --------------------------------------------------------------------------------------


class ArmPlant:
    """Fixed-base 3-link arm with optional wall contact (Eq. 5 + one-sided Eq. 37).

    The base joint is at the origin of the base frame (x towards the wall, z up). ``step``
    advances one RK4 step with the joint torques held constant.
    """

    def __init__(
        self,
        params: ArmParams | None = None,
        q0: Sequence[float] = (0.0, 0.0, 0.0),
        qd0: Sequence[float] = (0.0, 0.0, 0.0),
        wall: WallContact | None = None,
    ) -> None:
        self.params = params if params is not None else ArmParams()
        self.wall = wall
        self.t_s = 0.0
        c = _ArmCoefficients.of(self.params)
        self._mu = (c.mu00, c.mu11, c.mu22, c.mu01, c.mu02, c.mu12)
        self._gamma_g = tuple(self.params.gravity_m_s2 * g for g in c.gamma)
        self._lengths = tuple(float(v) for v in self.params.link_lengths_m)
        self._damping = tuple(float(v) for v in self.params.joint_damping_nm_s)
        self._wall_coeffs: tuple[float, ...] | None = None
        self._set_wall(wall)
        self._tau: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._x: list[float] = [float(v) for v in q0] + [float(v) for v in qd0]
        self.contact_force_n = 0.0
        self.tool_force_n: tuple[float, float] = (0.0, 0.0)
        self._update_contact()

    def _set_wall(self, wall: WallContact | None) -> None:
        self.wall = wall
        if wall is not None:
            self._wall_coeffs = (
                wall.surface_m,
                wall.stiffness_n_m,
                wall.damping_n_s_m,
                wall.friction_coeff,
                wall.friction_reg_speed_m_s,
                wall.surface_velocity_m_s,
            )
        else:
            self._wall_coeffs = None

    # ---- state access ----------------------------------------------------------------

    def joint_state(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Joint angles [rad] and rates [rad/s] as float tuples (no arrays: the fast path)."""
        x = self._x
        return (x[0], x[1], x[2]), (x[3], x[4], x[5])

    @property
    def q(self) -> np.ndarray:
        """Joint angles [rad]."""
        return np.array(self._x[0:3])

    @property
    def qd(self) -> np.ndarray:
        """Joint rates [rad/s]."""
        return np.array(self._x[3:6])

    def set_state(
        self, q: Sequence[float], qd: Sequence[float] = (0.0, 0.0, 0.0), t_s: float | None = None
    ) -> None:
        """Overwrite joint angles [rad], rates [rad/s] and optionally time [s]."""
        self._x = [float(v) for v in q] + [float(v) for v in qd]
        if t_s is not None:
            self.t_s = float(t_s)
        self._update_contact()

    def ee_pose(self) -> tuple[float, float, float]:
        """End-effector (x [m], z [m], tool angle [rad]) in the base frame.

        :func:`forward_kinematics` of the current joint angles, with the link lengths
        already converted (it runs once per recorded sample).
        """
        l1, l2, l3 = self._lengths
        t1 = self._x[0]
        t2 = t1 + self._x[1]
        t3 = t2 + self._x[2]
        x = l1 * math.sin(t1) + l2 * math.sin(t2) + l3 * math.sin(t3)
        z = -(l1 * math.cos(t1) + l2 * math.cos(t2) + l3 * math.cos(t3))
        return x, z, t3

    def ee_position(self) -> tuple[float, float]:
        """End-effector position (x, z) [m] in the base frame."""
        x, z, _ = self.ee_pose()
        return x, z

    def ee_velocity(self) -> tuple[float, float]:
        """End-effector velocity (x_dot, z_dot) [m/s] in the base frame."""
        _, _, xd, zd = self._tool_state(self._x)
        return xd, zd

    def energy(self) -> float:
        """Kinetic + gravitational potential + wall elastic energy [J].

        The wall term 1/2 k pen^2 is included while the tool penetrates the wall.
        """
        q = self._x[0:3]
        qd = np.array(self._x[3:6])
        kinetic = 0.5 * float(qd @ mass_matrix(self.params, q) @ qd)
        elastic = 0.0
        if self.wall is not None:
            pen = self.ee_position()[0] - self.wall.surface_m
            if pen > 0.0:
                elastic = 0.5 * self.wall.stiffness_n_m * pen * pen
        return kinetic + potential_energy(self.params, q) + elastic

    # ---- dynamics ----------------------------------------------------------------------

    def _tool_state(self, x: Sequence[float]) -> tuple[float, float, float, float]:
        """Tool (x [m], z [m], x_dot [m/s], z_dot [m/s]) in the base frame for state x."""
        l1, l2, l3 = self._lengths
        t1 = x[0]
        t2 = t1 + x[1]
        t3 = t2 + x[2]
        w1 = x[3]
        w2 = w1 + x[4]
        w3 = w2 + x[5]
        s1, c1 = math.sin(t1), math.cos(t1)
        s2, c2 = math.sin(t2), math.cos(t2)
        s3, c3 = math.sin(t3), math.cos(t3)
        px = l1 * s1 + l2 * s2 + l3 * s3
        pz = -(l1 * c1 + l2 * c2 + l3 * c3)
        vx = l1 * c1 * w1 + l2 * c2 * w2 + l3 * c3 * w3
        vz = l1 * s1 * w1 + l2 * s2 * w2 + l3 * s3 * w3
        return px, pz, vx, vz

    def _wall_force(self, px: float, pz: float, vx: float, vz: float) -> tuple[float, float]:
        """Wall force (fx, fz) [N] on the tool (same law as WallContact.force_on_tool)."""
        wc = self._wall_coeffs
        if wc is None:
            return 0.0, 0.0
        pen = px - wc[0]
        if pen <= 0.0:
            return 0.0, 0.0
        normal = wc[1] * pen + wc[2] * (vx - wc[5])
        if normal <= 0.0:
            return 0.0, 0.0
        friction = -wc[3] * normal * math.tanh(vz / wc[4]) if wc[3] != 0.0 else 0.0
        return -normal, friction

    def _deriv(self, _t: float, x: Sequence[float]) -> list[float]:
        """State derivative (qd, qdd) for the held joint torques."""
        qdd1, qdd2, qdd3 = self._joint_accelerations(x[0], x[1], x[2], x[3], x[4], x[5])
        return [x[3], x[4], x[5], qdd1, qdd2, qdd3]

    def _joint_accelerations(
        self, q1: float, q2: float, q3: float, qd1: float, qd2: float, qd3: float,
    ) -> tuple[float, float, float]:
        """Joint accelerations q_dd [rad/s^2] of Eq. 5 for the held joint torques."""
        l1, l2, l3 = self._lengths
        mu00, mu11, mu22, mu01, mu02, mu12 = self._mu
        gg1, gg2, gg3 = self._gamma_g
        d1, d2, d3 = self._damping
        t1 = q1
        t2 = t1 + q2
        t3 = t2 + q3
        w1 = qd1
        w2 = w1 + qd2
        w3 = w2 + qd3
        s1, c1 = math.sin(t1), math.cos(t1)
        s2, c2 = math.sin(t2), math.cos(t2)
        s3, c3 = math.sin(t3), math.cos(t3)
        # cos/sin(theta_a - theta_b) for the pairs (1,2), (2,3), (1,3).
        c12, s12 = math.cos(q2), -math.sin(q2)
        c23, s23 = math.cos(q3), -math.sin(q3)
        c13, s13 = math.cos(q2 + q3), -math.sin(q2 + q3)
        # Joint torques incl. damping, mapped to absolute-angle generalised forces.
        tau1, tau2, tau3 = self._tau
        tau1 -= d1 * qd1
        tau2 -= d2 * qd2
        tau3 -= d3 * qd3
        r1 = tau1 - tau2
        r2 = tau2 - tau3
        r3 = tau3
        # Centrifugal terms (C_abs w) and gravity (default gravity along -z).
        w1s, w2s, w3s = w1 * w1, w2 * w2, w3 * w3
        r1 -= mu01 * s12 * w2s + mu02 * s13 * w3s + gg1 * s1
        r2 -= -mu01 * s12 * w1s + mu12 * s23 * w3s + gg2 * s2
        r3 -= -mu02 * s13 * w1s - mu12 * s23 * w2s + gg3 * s3
        # Wall contact at the tool, mapped with J_abs^T; only a tool past the wall is pushed.
        wall = self._wall_coeffs
        if wall is not None:
            px = l1 * s1 + l2 * s2 + l3 * s3
            if px > wall[0]:
                vx = l1 * c1 * w1 + l2 * c2 * w2 + l3 * c3 * w3
                vz = l1 * s1 * w1 + l2 * s2 * w2 + l3 * s3 * w3
                fx, fz = self._wall_force(px, 0.0, vx, vz)
                if fx != 0.0 or fz != 0.0:
                    r1 += l1 * (fx * c1 + fz * s1)
                    r2 += l2 * (fx * c2 + fz * s2)
                    r3 += l3 * (fx * c3 + fz * s3)
        # Solve the symmetric 3x3 system M_abs theta_dd = r by cofactors.
        a, b, c = mu00, mu01 * c12, mu02 * c13
        d, e, f = mu11, mu12 * c23, mu22
        k00 = d * f - e * e
        k01 = c * e - b * f
        k02 = b * e - c * d
        k11 = a * f - c * c
        k12 = b * c - a * e
        k22 = a * d - b * b
        inv_det = 1.0 / (a * k00 + b * k01 + c * k02)
        a1 = (k00 * r1 + k01 * r2 + k02 * r3) * inv_det
        a2 = (k01 * r1 + k11 * r2 + k12 * r3) * inv_det
        a3 = (k02 * r1 + k12 * r2 + k22 * r3) * inv_det
        return a1, a2 - a1, a3 - a2

    def _rk4(self, dt: float) -> list[float]:
        """One classical RK4 step of ``dt`` [s] from the current state, torques held.

        The scheme (and the rounding) of :func:`~companion.sim.integrators.rk4_step_floats`
        written out for the six states ``(q, qd)``: the first half of every stage
        derivative is the stage's velocity, so only the accelerations are evaluated.
        """
        half = 0.5 * dt
        accel = self._joint_accelerations
        q1, q2, q3, w1, w2, w3 = self._x
        # k1 = (w, a)
        a1, a2, a3 = accel(q1, q2, q3, w1, w2, w3)
        # k2 = (u, b) at x + dt/2 k1
        u1, u2, u3 = w1 + half * a1, w2 + half * a2, w3 + half * a3
        b1, b2, b3 = accel(q1 + half * w1, q2 + half * w2, q3 + half * w3, u1, u2, u3)
        # k3 = (v, c) at x + dt/2 k2
        v1, v2, v3 = w1 + half * b1, w2 + half * b2, w3 + half * b3
        c1, c2, c3 = accel(q1 + half * u1, q2 + half * u2, q3 + half * u3, v1, v2, v3)
        # k4 = (y, d) at x + dt k3
        y1, y2, y3 = w1 + dt * c1, w2 + dt * c2, w3 + dt * c3
        d1, d2, d3 = accel(q1 + dt * v1, q2 + dt * v2, q3 + dt * v3, y1, y2, y3)
        sixth = dt / 6.0
        return [
            q1 + sixth * (w1 + 2.0 * (u1 + v1) + y1),
            q2 + sixth * (w2 + 2.0 * (u2 + v2) + y2),
            q3 + sixth * (w3 + 2.0 * (u3 + v3) + y3),
            w1 + sixth * (a1 + 2.0 * (b1 + c1) + d1),
            w2 + sixth * (a2 + 2.0 * (b2 + c2) + d2),
            w3 + sixth * (a3 + 2.0 * (b3 + c3) + d3),
        ]

    def _update_contact(self) -> None:
        px, pz, vx, vz = self._tool_state(self._x)
        self.tool_force_n = self._wall_force(px, pz, vx, vz)
        self.contact_force_n = max(0.0, -self.tool_force_n[0])

    def step(
        self,
        dt_s: float,
        joint_torque_nm: Sequence[float],
        disturbance_torque_nm: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance one RK4 step of dt_s [s] with joint torques [N m] held constant.

        disturbance_torque_nm [N m] is an external joint torque added to the applied one.
        Afterwards ``contact_force_n`` [N] is the wall's normal force at the new state.
        """
        self._tau = (
            float(joint_torque_nm[0]) + float(disturbance_torque_nm[0]),
            float(joint_torque_nm[1]) + float(disturbance_torque_nm[1]),
            float(joint_torque_nm[2]) + float(disturbance_torque_nm[2]),
        )
        wall = self.wall
        if wall is not None and wall.moving:  # held over the step at its middle
            self._set_wall(wall.at(self.t_s + 0.5 * dt_s))
        self._x = self._rk4(dt_s)
        self.t_s += dt_s
        if wall is not None and wall.moving:
            self._set_wall(wall.at(self.t_s))
        self._update_contact()

    def joint_acceleration(self, joint_torque_nm: Sequence[float]) -> np.ndarray:
        """Joint accelerations [rad/s^2] at the current state for the given torques [N m]."""
        saved = self._tau
        self._tau = (
            float(joint_torque_nm[0]),
            float(joint_torque_nm[1]),
            float(joint_torque_nm[2]),
        )
        try:
            return np.array(self._deriv(self.t_s, self._x)[3:6])
        finally:
            self._tau = saved
