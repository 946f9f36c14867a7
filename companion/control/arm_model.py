"""The controller's nominal arm model: ``B(q) q_dd + H(q, q_d) q_d + V(q)`` (paper Eq. 5).

This is what the controller *believes* (nominal masses and lengths of Section 5.1); the
simulated plant in ``sim/`` carries its own, perturbed model and the controller never
sees it.

Derivation (Lagrange, uniform rods with the centre of mass at mid-link, inertia
``m l^2 / 12``, optional point tool mass at the tip). In absolute angles
``theta = L q`` (L lower-triangular ones) the centre of link i is
``p_i = sum_{k<i} l_k u(theta_k) + a_i u(theta_i)``, ``u = (sin, -cos)``, so

    M_kl(theta) = mu_kl cos(theta_k - theta_l) + delta_kl I_k,
    mu_kl = sum_{i >= max(k,l)} m_i c_ik c_il,   c_ik = l_k (k < i), a_i (k = i)
    C_kl(theta, theta_dot) = mu_kl sin(theta_k - theta_l) theta_dot_l   (M_dot - 2C skew)
    G_k = -nu_k (g_x cos theta_k + g_z sin theta_k),   nu_k = sum_{i >= k} m_i c_ik

and in joint angles ``B = L^T M L``, ``H = L^T C L``, ``V = L^T G``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.control.arm_kinematics import absolute_angles


@dataclass(frozen=True, slots=True)
class ArmModelParams:
    """Nominal link masses [kg], lengths [m], tool mass [kg], gravity [m/s^2]."""

    link_masses_kg: tuple[float, float, float] = (0.26, 0.26, 0.18)
    link_lengths_m: tuple[float, float, float] = (0.25, 0.25, 0.4)
    tool_mass_kg: float = 0.0
    gravity_m_s2: float = 9.8


class ArmModel:
    """Nominal rigid-body model of the planar arm, evaluated with floats."""

    def __init__(self, params: ArmModelParams) -> None:
        self.params = params
        m = list(params.link_masses_kg)
        lengths = list(params.link_lengths_m)
        n = len(m)
        # bodies: the links (centre at mid-link) and the tool point mass at the tip
        bodies: list[tuple[float, list[float]]] = []
        for i in range(n):
            c = [lengths[k] if k < i else (0.5 * lengths[i] if k == i else 0.0) for k in range(n)]
            bodies.append((m[i], c))
        if params.tool_mass_kg > 0.0:
            bodies.append((params.tool_mass_kg, list(lengths)))
        self.mu = [[sum(mb * c[k] * c[l] for mb, c in bodies) for l in range(n)] for k in range(n)]
        self.nu = [sum(mb * c[k] for mb, c in bodies) for k in range(n)]
        self.inertia = [m[i] * lengths[i] ** 2 / 12.0 for i in range(n)]
        self.n = n
        if n == 3:  # the constants of _inverse_dynamics3, gathered once
            mu, inertia, nu = self.mu, self.inertia, self.nu
            self._diag3 = (inertia[0] + mu[0][0], inertia[1] + mu[1][1], inertia[2] + mu[2][2])
            self._mu3 = (mu[0][1], mu[0][2], mu[1][2])
            self._nu3 = (nu[0], nu[1], nu[2])

    def inverse_dynamics(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        qd_ref: Sequence[float],
        qdd_ref: Sequence[float],
        gravity_xz: tuple[float, float] | None = None,
    ) -> tuple[float, ...]:
        """``B(q) qdd_ref + H(q, qd) qd_ref + V(q)`` [N m] (the model part of Eqs. 23 / 44).

        ``gravity_xz`` is the gravity vector in the arm plane [m/s^2] (default ``(0, -g)``).
        """
        gx, gz = (0.0, -self.params.gravity_m_s2) if gravity_xz is None else gravity_xz
        if self.n == 3:
            return self._inverse_dynamics3(q, qd, qd_ref, qdd_ref, gx, gz)
        th = absolute_angles(q)
        thd = absolute_angles(qd)
        thd_r = absolute_angles(qd_ref)
        thdd_r = absolute_angles(qdd_ref)
        n = self.n
        mu = self.mu
        f = [0.0] * n
        for k in range(n):
            acc = self.inertia[k] * thdd_r[k] - self.nu[k] * (gx * math.cos(th[k]) + gz * math.sin(th[k]))
            for l in range(n):
                d = th[k] - th[l]
                acc += mu[k][l] * (math.cos(d) * thdd_r[l] + math.sin(d) * thd[l] * thd_r[l])
            f[k] = acc
        tau = [0.0] * n  # tau = L^T f: suffix sums
        run = 0.0
        for k in range(n - 1, -1, -1):
            run += f[k]
            tau[k] = run
        return tuple(tau)

    def _inverse_dynamics3(
        self, q: Sequence[float], qd: Sequence[float], qd_ref: Sequence[float], qdd_ref: Sequence[float],
        gx: float, gz: float,
    ) -> tuple[float, float, float]:
        """The same sums unrolled for three links (the 1 kHz hot path)."""
        t0 = q[0]
        t1 = t0 + q[1]
        t2 = t1 + q[2]
        w0 = qd[0]
        w1 = w0 + qd[1]
        w2 = w1 + qd[2]
        r0 = qd_ref[0]
        r1 = r0 + qd_ref[1]
        r2 = r1 + qd_ref[2]
        a0 = qdd_ref[0]
        a1 = a0 + qdd_ref[1]
        a2 = a1 + qdd_ref[2]
        c01, s01 = math.cos(t0 - t1), math.sin(t0 - t1)
        c02, s02 = math.cos(t0 - t2), math.sin(t0 - t2)
        c12, s12 = math.cos(t1 - t2), math.sin(t1 - t2)
        d0, d1, d2 = self._diag3  # I_k + mu_kk
        m01, m02, m12 = self._mu3
        n0, n1, n2 = self._nu3
        v0, v1, v2 = w0 * r0, w1 * r1, w2 * r2  # theta_dot_l * theta_r_dot_l
        f0 = d0 * a0 - n0 * (gx * math.cos(t0) + gz * math.sin(t0)) \
            + m01 * (c01 * a1 + s01 * v1) + m02 * (c02 * a2 + s02 * v2)
        f1 = d1 * a1 - n1 * (gx * math.cos(t1) + gz * math.sin(t1)) \
            + m01 * (c01 * a0 - s01 * v0) + m12 * (c12 * a2 + s12 * v2)
        f2 = d2 * a2 - n2 * (gx * math.cos(t2) + gz * math.sin(t2)) \
            + m02 * (c02 * a0 - s02 * v0) + m12 * (c12 * a1 - s12 * v1)
        return f0 + f1 + f2, f1 + f2, f2

    def solve_mass_matrix3(self, q: Sequence[float], rhs: Sequence[float]) -> tuple[float, float, float]:
        """``B(q)^-1 rhs`` for the three-link arm, in floats (symmetric cofactors): the joint
        accelerations [rad/s^2] for generalised forces ``rhs`` [N m] (forward dynamics)."""
        mu, inertia = self.mu, self.inertia
        # absolute-angle mass matrix: cos(theta_k - theta_l) are cos q2, cos q3, cos(q2 + q3)
        a00, a11, a22 = mu[0][0] + inertia[0], mu[1][1] + inertia[1], mu[2][2] + inertia[2]
        a01 = mu[0][1] * math.cos(q[1])
        a12 = mu[1][2] * math.cos(q[2])
        a02 = mu[0][2] * math.cos(q[1] + q[2])
        # B = L^T A L (theta = L q): B_ij sums A_kl over k >= i, l >= j
        b22 = a22
        b12 = a12 + a22
        b02 = a02 + b12
        b11 = a11 + 2.0 * a12 + a22
        b01 = a01 + a02 + b11
        b00 = a00 + b11 + 2.0 * (a01 + a02)
        k00 = b11 * b22 - b12 * b12
        k01 = b02 * b12 - b01 * b22
        k02 = b01 * b12 - b02 * b11
        k11 = b00 * b22 - b02 * b02
        k12 = b01 * b02 - b00 * b12
        k22 = b00 * b11 - b01 * b01
        inv_det = 1.0 / (b00 * k00 + b01 * k01 + b02 * k02)
        r0, r1, r2 = rhs[0], rhs[1], rhs[2]
        return ((k00 * r0 + k01 * r1 + k02 * r2) * inv_det,
                (k01 * r0 + k11 * r1 + k12 * r2) * inv_det,
                (k02 * r0 + k12 * r1 + k22 * r2) * inv_det)

    def mass_matrix_column0(self, q: Sequence[float]) -> tuple[float, float, float]:
        """First column of ``B(q)`` [kg m^2]: how joint 1's axis couples to every joint."""
        mu, inertia = self.mu, self.inertia
        a11, a22 = mu[1][1] + inertia[1], mu[2][2] + inertia[2]
        a01 = mu[0][1] * math.cos(q[1])
        a12 = mu[1][2] * math.cos(q[2])
        a02 = mu[0][2] * math.cos(q[1] + q[2])
        b11 = a11 + 2.0 * a12 + a22
        b00 = mu[0][0] + inertia[0] + b11 + 2.0 * (a01 + a02)
        return b00, a01 + a02 + b11, a02 + a12 + a22

    def free_base_inertial_correction(
        self, q: Sequence[float], qdd: Sequence[float], base_inertia_kg_m2: float
    ) -> tuple[float, float, float]:
        """``(B_red - B) qdd`` [N m] for an arm whose base turns freely about joint 1's axis.

        A body of pitch inertia ``I_b`` that nothing holds at the control rate takes joint 1's
        reaction; eliminating its angle (no torque on it) leaves the arm the reduced inertia
        ``B_red = B - b b^T / (I_b + B_00)``, ``b`` the first column of ``B`` (a rotation-only
        model: the base's translation is left out)."""
        b0, b1, b2 = self.mass_matrix_column0(q)
        k = (b0 * qdd[0] + b1 * qdd[1] + b2 * qdd[2]) / (base_inertia_kg_m2 + b0)
        return -b0 * k, -b1 * k, -b2 * k

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """``B(q)`` [kg m^2] as a numpy array (tests, analysis)."""
        th = absolute_angles(q)
        n = self.n
        m_abs = np.array([[self.mu[k][l] * math.cos(th[k] - th[l]) for l in range(n)] for k in range(n)])
        m_abs += np.diag(self.inertia)
        lower = np.tril(np.ones((n, n)))
        return np.asarray(lower.T @ m_abs @ lower)

    def coriolis_matrix(self, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
        """``H(q, q_dot)`` [kg m^2/s] with ``B_dot - 2H`` skew-symmetric (Eq. 53)."""
        th = absolute_angles(q)
        thd = absolute_angles(qd)
        n = self.n
        c_abs = np.array(
            [[self.mu[k][l] * math.sin(th[k] - th[l]) * thd[l] for l in range(n)] for k in range(n)]
        )
        lower = np.tril(np.ones((n, n)))
        return np.asarray(lower.T @ c_abs @ lower)

    def gravity_torque(self, q: Sequence[float], gravity_xz: tuple[float, float] | None = None) -> np.ndarray:
        """``V(q)`` [N m]."""
        zeros = [0.0] * self.n
        return np.array(self.inverse_dynamics(q, zeros, zeros, zeros, gravity_xz))
