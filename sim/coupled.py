"""Quadrotor with the 3-link arm mounted underneath: fully coupled floating-base plant.

The paper (Fang & Mao 2024, Section 3) models the platform (Eqs. 1-4) and the arm (Eq. 5)
apart and treats their interaction as a disturbance; this plant integrates them together,
so arm motion and the wall force push the platform back.

Model. Bodies: the platform (mass m_0 = ``QuadrotorParams.mass_kg``, the bare platform,
principal inertia I_0, centre of mass at the body origin), three uniform rods and an
optional tool point mass. The arm base joint sits at ``mount_offset_body_m`` in the body
frame and the arm moves in the body x-z plane with the geometry of docs/conventions.md
(absolute angle theta_k from body -z, positive towards body +x, i.e. a rotation about
body -y). A rod along the unit vector u has the thin-rod inertia (m l^2 / 12)(1 - u u^T).

Generalised speeds ``nu = (v [world, m/s], w [body, rad/s], q_dot [rad/s])`` with the
attitude as a unit quaternion. Kane's method: with the partial velocities of body k,
``v_k = v + R(-[s_k]x w + J_k q_dot)`` and ``Omega_k = R(w + A_k q_dot)``
(A_k q_dot = -theta_dot_k e_y), the equations are ``M(q, R) nu_dot + b = Q`` with the 9x9
floating-base mass matrix

* M_vv = m I, M_vw = -R [c]x, M_vq = R sum m_k J_k,
* M_ww = sum(I_k - m_k [s_k]x^2), M_wq = sum(m_k [s_k]x J_k + I_k A_k),
* M_qq = sum(m_k J_k^T J_k + A_k^T I_k A_k),

the velocity-product terms (beta_k = w x (w x s_k) + 2 w x s_k_dot + J_k_dot q_dot,
gamma_k = I_k (w x w_k) + (w + w_k) x I_k (w + w_k)) mapped by the same partial
velocities, and generalised forces from thrust (T R e3), gravity on every body, the body
torques, the joint torques (internal: they appear only in the q rows; the reaction on the
platform comes through M), joint damping, the optional rotor gyroscopic torque and the
wall force at the tool. Base and joint accelerations are solved together.

Ground (``ground=True``): as for :class:`~companion.sim.quadrotor.QuadrotorPlant`, the
platform rests on z = 0 (held level and still; the arm keeps moving on the fixed base)
until thrust plus external vertical force exceeds the total weight. The arm is not
collision-checked against the ground.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.sim.arm import ArmParams, _ArmCoefficients
from companion.sim.contact import WallContact
from companion.sim.integrators import rk4_step, rk4_step_floats
from companion.sim.quadrotor import (
    QuadrotorParams,
    euler_floats_from_quaternion,
    euler_from_quaternion,
    euler_rate_from_body_rate,
    quaternion_from_euler,
    rotation_from_quaternion,
)

__all__ = ["CoupledPlant"]

_sin, _cos = math.sin, math.cos
Vec3 = tuple[float, float, float]

_E_Y = np.array([0.0, 1.0, 0.0])
_LOWER_ONES = np.tril(np.ones((3, 3)))  # theta = S q


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x (3x3) of a 3-vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _skew_stack(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of a stack of 3-vectors, shape (n, 3, 3)."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1] = -v[:, 2]
    out[:, 0, 2] = v[:, 1]
    out[:, 1, 0] = v[:, 2]
    out[:, 1, 2] = -v[:, 0]
    out[:, 2, 0] = -v[:, 1]
    out[:, 2, 1] = v[:, 0]
    return out


def _solve_sym3(
    a11: float, a12: float, a13: float, a22: float, a23: float, a33: float,
    b1: float, b2: float, b3: float,
) -> tuple[float, float, float]:
    """Solve the symmetric 3x3 system [[a11 a12 a13] [a12 a22 a23] [a13 a23 a33]] x = b."""
    k11 = a22 * a33 - a23 * a23
    k12 = a13 * a23 - a12 * a33
    k13 = a12 * a23 - a13 * a22
    k22 = a11 * a33 - a13 * a13
    k23 = a12 * a13 - a11 * a23
    k33 = a11 * a22 - a12 * a12
    inv_det = 1.0 / (a11 * k11 + a12 * k12 + a13 * k13)
    return (
        (k11 * b1 + k12 * b2 + k13 * b3) * inv_det,
        (k12 * b1 + k22 * b2 + k23 * b3) * inv_det,
        (k13 * b1 + k23 * b2 + k33 * b3) * inv_det,
    )


class _Kinematics:
    """Arm geometry in the body frame for one joint state (all arrays body-frame, SI)."""

    __slots__ = (
        "centripetal",
        "com",
        "com_jac",
        "link_inertia",
        "link_rate",
        "tool",
        "tool_centripetal",
        "tool_jac",
    )

    com: np.ndarray  # (4, 3): link centres of mass and the tool [m]
    com_jac: np.ndarray  # (4, 3, 3): d com / d q
    centripetal: np.ndarray  # (4, 3): J_dot q_dot of each point [m/s^2]
    link_inertia: np.ndarray  # (4, 3, 3): inertia about the point [kg m^2]
    link_rate: np.ndarray  # (4, 3): angular velocity of each body relative to B [rad/s]
    tool: np.ndarray
    tool_jac: np.ndarray
    tool_centripetal: np.ndarray


class CoupledPlant:
    """Quadrotor + planar 3-link arm, floating-base rigid multibody (see module docstring).

    ``step`` advances one RK4 step with thrust [N], body torques [N m] and joint torques
    [N m] held constant. The wall (if any) is the plane x = x_wall in the world frame.
    """

    def __init__(
        self,
        quad: QuadrotorParams | None = None,
        arm: ArmParams | None = None,
        mount_offset_body_m: Sequence[float] = (0.0, 0.0, -0.1),
        wall: WallContact | None = None,
        q0: Sequence[float] = (0.0, 0.0, 0.0),
        position_m: Sequence[float] = (0.0, 0.0, 0.0),
        ground: bool = True,
        yaw_rad: float = 0.0,
    ) -> None:
        self.quad_params = quad if quad is not None else QuadrotorParams()
        self.arm_params = arm if arm is not None else ArmParams()
        self.wall = wall
        self.ground = ground
        self.t_s = 0.0
        self.mount_offset_body_m = np.asarray(mount_offset_body_m, dtype=float)
        qp, ap = self.quad_params, self.arm_params
        self._lengths = np.asarray(ap.link_lengths_m, dtype=float)
        link_m = np.asarray(ap.link_masses_kg, dtype=float)
        self._point_masses = np.concatenate([link_m, [float(ap.tool_mass_kg)]])  # (4,)
        self._rod_inertia = link_m * self._lengths**2 / 12.0  # (3,)
        self._platform_mass = float(qp.mass_kg)
        self._platform_inertia = np.diag(np.asarray(qp.inertia_kg_m2, dtype=float))
        self.total_mass_kg = self._platform_mass + float(self._point_masses.sum())
        self._g = float(qp.gravity_m_s2)
        self._gyro = float(qp.rotor_inertia_kg_m2 * qp.rotor_speed_rad_s)
        self._drag = float(qp.linear_drag_n_s_m)
        self._damping = np.asarray(ap.joint_damping_nm_s, dtype=float)
        # Distance along link b of the point of body k (links 0-2: the COM, 3: the tool).
        lever = np.zeros((4, 3))
        for k in range(4):
            for b in range(min(k + 1, 3)):
                lever[k, b] = self._lengths[b] * (0.5 if b == k else 1.0)
        self._lever = lever
        # A_k: body-relative angular velocity of link k is A_k q_dot = -theta_dot_k e_y.
        a_mats = np.zeros((4, 3, 3))
        a_mats[:3, 1, :] = -_LOWER_ONES
        self._a_mats = a_mats
        # Float constants of the closed-form derivative.
        coeff = _ArmCoefficients.of(ap)
        self._mu_rows = tuple(tuple(float(v) for v in row) for row in coeff.mu())
        self._gamma = coeff.gamma
        total = float(qp.mass_kg) + float(self._point_masses.sum())
        g_ = coeff.gamma
        # mu_ab - gamma_a gamma_b / m_total: (00, 11, 22, 01, 02, 12).
        self._mu_reduced = (
            coeff.mu00 - g_[0] * g_[0] / total,
            coeff.mu11 - g_[1] * g_[1] / total,
            coeff.mu22 - g_[2] * g_[2] / total,
            coeff.mu01 - g_[0] * g_[1] / total,
            coeff.mu02 - g_[0] * g_[2] / total,
            coeff.mu12 - g_[1] * g_[2] / total,
        )
        self._rho = tuple(float(v) for v in self._rod_inertia)
        self._lever_rows = tuple(tuple(float(v) for v in row) for row in lever)
        self._mass_list = tuple(float(v) for v in self._point_masses)
        self._length_tuple = tuple(float(v) for v in self._lengths)
        self._half_lengths = tuple(0.5 * v for v in self._length_tuple)
        self._platform_inertia_diag = tuple(float(v) for v in qp.inertia_kg_m2)
        self._mount_xyz = tuple(float(v) for v in self.mount_offset_body_m)
        self._mount_xz = (self._mount_xyz[0], self._mount_xyz[2])
        # The closed form needs the arm plane through the body centre of mass (mount y = 0).
        self.use_closed_form = float(self.mount_offset_body_m[1]) == 0.0
        # Held inputs.
        self._thrust = 0.0
        self._torque_tuple: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._ext_force_tuple: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._joint_torque_tuple: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._damping_tuple = tuple(float(v) for v in self._damping)
        self.on_ground = False
        self.contact_force_n = 0.0
        self._tool_force: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._xa = np.zeros(19)  # the state; _xl: the same as floats (see _x)
        self._xl: list[float] = self._xa.tolist()
        self.set_state(position_m=position_m, attitude_rad=(0.0, 0.0, yaw_rad), q=q0)

    # ---- state -----------------------------------------------------------------------

    def set_state(
        self,
        position_m: Sequence[float] | None = None,
        velocity_m_s: Sequence[float] | None = None,
        attitude_rad: Sequence[float] | None = None,
        body_rate_rad_s: Sequence[float] | None = None,
        q: Sequence[float] | None = None,
        qd: Sequence[float] | None = None,
        t_s: float | None = None,
    ) -> None:
        """Overwrite parts of the state (m, m/s world, rad Z-Y-X, rad/s body, rad, rad/s, s)."""
        x = self._xa
        if position_m is not None:
            x[0:3] = position_m
        if attitude_rad is not None:
            x[3:7] = quaternion_from_euler(*(float(v) for v in attitude_rad))
        if velocity_m_s is not None:
            x[7:10] = velocity_m_s
        if body_rate_rad_s is not None:
            x[10:13] = body_rate_rad_s
        if q is not None:
            x[13:16] = q
        if qd is not None:
            x[16:19] = qd
        if t_s is not None:
            self.t_s = float(t_s)
        self.on_ground = self.ground and x[2] <= 0.0 and x[9] <= 0.0
        if self.on_ground:
            self._settle_on_ground()
        self._xl = x.tolist()
        self._update_contact()

    @property
    def _x(self) -> np.ndarray:
        """The state (position, quaternion, velocity, body rate, q, qd); in place changes
        must be followed by ``_xl = _x.tolist()``, assignments keep both."""
        return self._xa

    @_x.setter
    def _x(self, x: np.ndarray) -> None:
        self._xa = np.asarray(x, dtype=float)
        self._xl = self._xa.tolist()

    @property
    def position_m(self) -> np.ndarray:
        """Platform centre-of-mass position in the world frame [m]."""
        return self._xa[0:3].copy()

    @property
    def velocity_m_s(self) -> np.ndarray:
        """Platform velocity in the world frame [m/s]."""
        return self._xa[7:10].copy()

    @property
    def quaternion(self) -> np.ndarray:
        """Platform attitude quaternion (w, x, y, z), body -> world."""
        return self._xa[3:7].copy()

    @property
    def rotation(self) -> np.ndarray:
        """Body-to-world rotation matrix (3x3)."""
        return rotation_from_quaternion(self._xa[3:7])

    @property
    def attitude_rad(self) -> np.ndarray:
        """Platform (roll, pitch, yaw) [rad], Z-Y-X."""
        return np.array(euler_floats_from_quaternion(*self._xa[3:7].tolist()))

    @property
    def body_rate_rad_s(self) -> np.ndarray:
        """Platform body rates (p, q, r) [rad/s]."""
        return self._xa[10:13].copy()

    @property
    def euler_rate_rad_s(self) -> np.ndarray:
        """Z-Y-X Euler-angle rates [rad/s] (exact conversion from the body rates)."""
        return euler_rate_from_body_rate(self.attitude_rad, self._xa[10:13].tolist())

    def pose_floats(self) -> tuple[Vec3, Vec3, Vec3, Vec3]:
        """(position [m], attitude [rad], velocity [m/s], body rate [rad/s]) as float tuples:
        the values of :attr:`position_m`, :attr:`attitude_rad`, :attr:`velocity_m_s` and
        :attr:`body_rate_rad_s` without four arrays."""
        (px, py, pz, qw, qx, qy, qz, vx, vy, vz, wx, wy, wz) = self._xl[0:13]
        return (px, py, pz), euler_floats_from_quaternion(qw, qx, qy, qz), (vx, vy, vz), (wx, wy, wz)

    def joint_floats(self) -> tuple[Vec3, Vec3]:
        """(q [rad], qd [rad/s]) as float tuples (the values of :attr:`q`, :attr:`qd`)."""
        q1, q2, q3, qd1, qd2, qd3 = self._xl[13:19]
        return (q1, q2, q3), (qd1, qd2, qd3)

    @property
    def q(self) -> np.ndarray:
        """Arm joint angles [rad] (relative, conventions.md)."""
        return self._xa[13:16].copy()

    @property
    def qd(self) -> np.ndarray:
        """Arm joint rates [rad/s]."""
        return self._xa[16:19].copy()

    # ---- kinematics --------------------------------------------------------------------

    def _kinematics(self, q: np.ndarray, qd: np.ndarray) -> _Kinematics:
        theta = np.cumsum(q)
        theta_dot = np.cumsum(qd)
        sin_t, cos_t = np.sin(theta), np.cos(theta)
        zeros = np.zeros(3)
        u = np.stack([sin_t, zeros, -cos_t], axis=1)  # link directions (3, 3)
        du = np.stack([cos_t, zeros, sin_t], axis=1)  # d u / d theta
        lever = self._lever  # (4, 3)
        com = self.mount_offset_body_m + lever @ u  # (4, 3)
        # d point / d theta_b = lever[k, b] du_b -> (4, 3 coords, 3 thetas); then * S.
        jac_theta = np.einsum("kb,bi->kib", lever, du)
        com_jac = jac_theta @ _LOWER_ONES
        centripetal = -(lever * theta_dot**2) @ u
        inertia = np.zeros((4, 3, 3))
        inertia[:3] = self._rod_inertia[:, None, None] * (
            np.eye(3)[None, :, :] - u[:, :, None] * u[:, None, :]
        )
        link_rate = np.zeros((4, 3))
        link_rate[:3, 1] = -theta_dot
        kin = _Kinematics()
        kin.com = com
        kin.com_jac = com_jac
        kin.centripetal = centripetal
        kin.link_inertia = inertia
        kin.link_rate = link_rate
        kin.tool = com[3]
        kin.tool_jac = com_jac[3]
        kin.tool_centripetal = centripetal[3]
        return kin

    def _mass_matrix_and_bias(
        self, rot: np.ndarray, omega: np.ndarray, qd: np.ndarray, kin: _Kinematics
    ) -> tuple[np.ndarray, np.ndarray]:
        """Floating-base mass matrix M (9x9) and velocity-product vector b (9)."""
        m = self._point_masses  # (4,)
        s = kin.com
        jac = kin.com_jac
        inertia = kin.link_inertia
        a_mats = self._a_mats
        s_skew = _skew_stack(s)  # (4, 3, 3)
        m_s = m[:, None] * s
        c = m_s.sum(axis=0)
        m_jac = m[:, None, None] * jac
        sum_m_jac = m_jac.sum(axis=0)
        big = np.zeros((9, 9))
        big[0:3, 0:3] = self.total_mass_kg * np.eye(3)
        m_vw = -rot @ _skew(c)
        big[0:3, 3:6] = m_vw
        big[3:6, 0:3] = m_vw.T
        m_vq = rot @ sum_m_jac
        big[0:3, 6:9] = m_vq
        big[6:9, 0:3] = m_vq.T
        s_skew_m = m[:, None, None] * s_skew
        point_inertia = -np.einsum("kij,kjl->il", s_skew_m, s_skew)
        big[3:6, 3:6] = self._platform_inertia + inertia.sum(axis=0) + point_inertia
        i_a = inertia @ a_mats  # (4, 3, 3)
        m_wq = np.einsum("kij,kjl->il", s_skew_m, jac) + i_a.sum(axis=0)
        big[3:6, 6:9] = m_wq
        big[6:9, 3:6] = m_wq.T
        big[6:9, 6:9] = np.einsum("kji,kjl->il", m_jac, jac) + np.einsum(
            "kji,kjl->il", a_mats, i_a
        )
        # Velocity products.
        s_dot = jac @ qd  # (4, 3)
        w_cross_s = np.cross(omega, s)
        beta = np.cross(omega, w_cross_s) + 2.0 * np.cross(omega, s_dot) + kin.centripetal
        w_rel = kin.link_rate
        w_abs = omega + w_rel
        gamma = np.einsum("kij,kj->ki", inertia, np.cross(omega, w_rel)) + np.cross(
            w_abs, np.einsum("kij,kj->ki", inertia, w_abs)
        )
        m_beta = m[:, None] * beta
        bias = np.empty(9)
        bias[0:3] = rot @ m_beta.sum(axis=0)
        i0w = self._platform_inertia @ omega
        bias[3:6] = np.cross(s, m_beta).sum(axis=0) + gamma.sum(axis=0) + np.cross(omega, i0w)
        bias[6:9] = np.einsum("kji,kj->i", jac, m_beta) + np.einsum("kji,kj->i", a_mats, gamma)
        return big, bias

    def _wall_force_world(
        self, pos: np.ndarray, rot: np.ndarray, vel: np.ndarray, omega: np.ndarray,
        qd: np.ndarray, kin: _Kinematics,
    ) -> np.ndarray:
        """Wall force on the tool in the world frame [N] (zero without a wall)."""
        if self.wall is None:
            return np.zeros(3)
        tool_world = pos + rot @ kin.tool
        if tool_world[0] <= self.wall.x_wall_m:
            return np.zeros(3)
        tool_vel = vel + rot @ (np.cross(omega, kin.tool) + kin.tool_jac @ qd)
        return np.array(self.wall.force_on_tool_3d(tool_world, tool_vel))

    # ---- dynamics ----------------------------------------------------------------------

    def _generalized_forces(
        self, x: np.ndarray, rot: np.ndarray, kin: _Kinematics
    ) -> np.ndarray:
        """Generalised forces Q (9) for the held inputs: v rows world, w and q rows body."""
        pos, vel, omega, qd = x[0:3], x[7:10], x[10:13], x[16:19]
        m = self._point_masses
        gravity_w = np.array([0.0, 0.0, -self._g])
        gravity_b = rot.T @ gravity_w
        c = (m[:, None] * kin.com).sum(axis=0)
        sum_m_jac = (m[:, None, None] * kin.com_jac).sum(axis=0)
        gen = np.empty(9)
        gen[0:3] = (
            self._thrust * rot[:, 2]
            + self.total_mass_kg * gravity_w
            + np.array(self._ext_force_tuple)
            - self._drag * vel
        )
        gen[3:6] = np.array(self._torque_tuple) + np.cross(c, gravity_b)
        if self._gyro != 0.0:
            gen[3:6] -= self._gyro * np.array([omega[1], -omega[0], 0.0])
        gen[6:9] = (
            np.array(self._joint_torque_tuple) - self._damping * qd + sum_m_jac.T @ gravity_b
        )
        force_w = self._wall_force_world(pos, rot, vel, omega, qd, kin)
        if force_w.any():
            force_b = rot.T @ force_w
            gen[0:3] += force_w
            gen[3:6] += np.cross(kin.tool, force_b)
            gen[6:9] += kin.tool_jac.T @ force_b
        return gen

    def _deriv_reference(self, _t: float, x: np.ndarray) -> np.ndarray:
        """State derivative from the explicit 9x9 mass matrix (numpy; general mount).

        Slower than :meth:`_deriv_fast`; used for mounts off the body x-z plane and as the
        reference the fast closed form is tested against.
        """
        quat, vel, omega, q, qd = x[3:7], x[7:10], x[10:13], x[13:16], x[16:19]
        rot = rotation_from_quaternion(quat)
        kin = self._kinematics(q, qd)
        big, bias = self._mass_matrix_and_bias(rot, omega, qd, kin)
        rhs = self._generalized_forces(x, rot, kin) - bias
        dx = np.zeros(19)
        dx[13:16] = qd
        if self.on_ground:
            dx[16:19] = np.linalg.solve(big[6:9, 6:9], rhs[6:9])
            return dx
        acc = np.linalg.solve(big, rhs)
        w0, w1, w2, w3 = quat
        p, qq, r = omega
        dx[0:3] = vel
        dx[3:7] = 0.5 * np.array(
            [
                -(w1 * p + w2 * qq + w3 * r),
                w0 * p + w2 * r - w3 * qq,
                w0 * qq + w3 * p - w1 * r,
                w0 * r + w1 * qq - w2 * p,
            ]
        )
        dx[7:10], dx[10:13], dx[16:19] = acc[0:3], acc[3:6], acc[6:9]
        return dx

    def _deriv_fast(self, _t: float, x: Sequence[float]) -> list[float]:
        """State derivative in closed form on floats (mount in the body x-z plane).

        Same equations as :meth:`_deriv_reference`. The linear-acceleration rows are
        eliminated in the body frame (their Schur complement does not depend on R); the
        planar arm then decouples the rest into a 2x2 system (w_x, w_z) and a 4x4 system
        (w_y, theta_1..3), solved by elimination. Joint quantities are worked in the
        absolute angles theta = S q, as in :mod:`companion.sim.arm`.
        """
        (_, _, _, qw, qx, qy, qz, vx, vy, vz, wx, wy, wz, q1, q2, q3, qd1, qd2, qd3) = x
        # Rotation matrix (body -> world) of the possibly non-unit quaternion.
        s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
        r00 = 1.0 - s * (qy * qy + qz * qz)
        r01 = s * (qx * qy - qw * qz)
        r02 = s * (qx * qz + qw * qy)
        r10 = s * (qx * qy + qw * qz)
        r11 = 1.0 - s * (qx * qx + qz * qz)
        r12 = s * (qy * qz - qw * qx)
        r20 = s * (qx * qz - qw * qy)
        r21 = s * (qy * qz + qw * qx)
        r22 = 1.0 - s * (qx * qx + qy * qy)
        # Arm geometry in the body x-z plane: u_b = (sin, -cos), du_b/dtheta = (cos, sin).
        th1 = q1 + q2
        th2 = th1 + q3
        d0 = qd1
        d1 = qd1 + qd2
        d2 = d1 + qd3
        s0, s1, s2 = _sin(q1), _sin(th1), _sin(th2)
        c0, c1, c2 = _cos(q1), _cos(th1), _cos(th2)
        m0, m1, m2, m3 = self._mass_list
        gam = self._gamma
        mount_x, mount_z = self._mount_xz
        l0, l1, l2 = self._length_tuple
        h0, h1, h2 = self._half_lengths
        # Per link: velocity of the link direction, and its centripetal acceleration.
        v0x, v0z, v1x, v1z, v2x, v2z = c0 * d0, s0 * d0, c1 * d1, s1 * d1, c2 * d2, s2 * d2
        k0x, k0z = -s0 * d0 * d0, c0 * d0 * d0
        k1x, k1z = -s1 * d1 * d1, c1 * d1 * d1
        k2x, k2z = -s2 * d2 * d2, c2 * d2 * d2
        # Joints 2, 3 and the tool: position, velocity, centripetal acceleration (body).
        j1x, j1z = mount_x + l0 * s0, mount_z - l0 * c0
        j2x, j2z = j1x + l1 * s1, j1z - l1 * c1
        tool_x, tool_z = j2x + l2 * s2, j2z - l2 * c2
        jv1x, jv1z = l0 * v0x, l0 * v0z
        jv2x, jv2z = jv1x + l1 * v1x, jv1z + l1 * v1z
        jk1x, jk1z = l0 * k0x, l0 * k0z
        jk2x, jk2z = jk1x + l1 * k1x, jk1z + l1 * k1z
        # Points: the links' centres of mass (0-2) and the tool (3), body x-z: position s,
        # velocity s_dot, centripetal acceleration; beta = w x (w x s) + 2 w x s_dot + J_dot q_dot.
        # Written out per point (a loop over per-point tuples cost ~1/3 of this function's
        # time); a massless point (no tool) contributes nothing.
        tool_sdx, tool_sdz = jv2x + l2 * v2x, jv2z + l2 * v2z
        w2 = wx * wx + wy * wy + wz * wz
        cx = cz = 0.0
        isxx = iszz = isxz = 0.0
        bvx = bvy = bvz = 0.0
        bwx = bwy = bwz = 0.0
        bx0 = bz0 = msx0 = msz0 = bx1 = bz1 = msx1 = msz1 = 0.0
        bx2 = bz2 = msx2 = msz2 = bx3 = bz3 = msx3 = msz3 = 0.0
        if m0 != 0.0:
            sx, sz, sdx, sdz = mount_x + h0 * s0, mount_z - h0 * c0, h0 * v0x, h0 * v0z
            ws = wx * sx + wz * sz
            bx = m0 * (wx * ws - sx * w2 + 2.0 * wy * sdz + h0 * k0x)
            by = m0 * (wy * ws + 2.0 * (wz * sdx - wx * sdz))
            bz = m0 * (wz * ws - sz * w2 - 2.0 * wy * sdx + h0 * k0z)
            bvx += bx
            bvy += by
            bvz += bz
            bwx -= sz * by
            bwy += sz * bx - sx * bz
            bwz += sx * by
            mx_k, mz_k = m0 * sx, m0 * sz
            cx += mx_k
            cz += mz_k
            isxx += mz_k * sz
            iszz += mx_k * sx
            isxz -= mx_k * sz
            bx0, bz0, msx0, msz0 = bx, bz, mx_k, mz_k
        if m1 != 0.0:
            sx, sz, sdx, sdz = j1x + h1 * s1, j1z - h1 * c1, jv1x + h1 * v1x, jv1z + h1 * v1z
            ws = wx * sx + wz * sz
            bx = m1 * (wx * ws - sx * w2 + 2.0 * wy * sdz + (jk1x + h1 * k1x))
            by = m1 * (wy * ws + 2.0 * (wz * sdx - wx * sdz))
            bz = m1 * (wz * ws - sz * w2 - 2.0 * wy * sdx + (jk1z + h1 * k1z))
            bvx += bx
            bvy += by
            bvz += bz
            bwx -= sz * by
            bwy += sz * bx - sx * bz
            bwz += sx * by
            mx_k, mz_k = m1 * sx, m1 * sz
            cx += mx_k
            cz += mz_k
            isxx += mz_k * sz
            iszz += mx_k * sx
            isxz -= mx_k * sz
            bx1, bz1, msx1, msz1 = bx, bz, mx_k, mz_k
        if m2 != 0.0:
            sx, sz, sdx, sdz = j2x + h2 * s2, j2z - h2 * c2, jv2x + h2 * v2x, jv2z + h2 * v2z
            ws = wx * sx + wz * sz
            bx = m2 * (wx * ws - sx * w2 + 2.0 * wy * sdz + (jk2x + h2 * k2x))
            by = m2 * (wy * ws + 2.0 * (wz * sdx - wx * sdz))
            bz = m2 * (wz * ws - sz * w2 - 2.0 * wy * sdx + (jk2z + h2 * k2z))
            bvx += bx
            bvy += by
            bvz += bz
            bwx -= sz * by
            bwy += sz * bx - sx * bz
            bwz += sx * by
            mx_k, mz_k = m2 * sx, m2 * sz
            cx += mx_k
            cz += mz_k
            isxx += mz_k * sz
            iszz += mx_k * sx
            isxz -= mx_k * sz
            bx2, bz2, msx2, msz2 = bx, bz, mx_k, mz_k
        if m3 != 0.0:
            sx, sz, sdx, sdz = tool_x, tool_z, tool_sdx, tool_sdz
            ws = wx * sx + wz * sz
            bx = m3 * (wx * ws - sx * w2 + 2.0 * wy * sdz + (jk2x + l2 * k2x))
            by = m3 * (wy * ws + 2.0 * (wz * sdx - wx * sdz))
            bz = m3 * (wz * ws - sz * w2 - 2.0 * wy * sdx + (jk2z + l2 * k2z))
            bvx += bx
            bvy += by
            bvz += bz
            bwx -= sz * by
            bwy += sz * bx - sx * bz
            bwz += sx * by
            mx_k, mz_k = m3 * sx, m3 * sz
            cx += mx_k
            cz += mz_k
            isxx += mz_k * sz
            iszz += mx_k * sx
            isxz -= mx_k * sz
            bx3, bz3, msx3, msz3 = bx, bz, mx_k, mz_k
        # Map to the absolute joint angles: point k moves with theta_b by lever_kb, which is
        # l_b / 2 for its own link, l_b for the links before it (suffix sums over k > b).
        tail_bx2, tail_bz2 = bx3, bz3
        tail_bx1, tail_bz1 = tail_bx2 + bx2, tail_bz2 + bz2
        tail_bx0, tail_bz0 = tail_bx1 + bx1, tail_bz1 + bz1
        bth0 = c0 * (h0 * bx0 + l0 * tail_bx0) + s0 * (h0 * bz0 + l0 * tail_bz0)
        bth1 = c1 * (h1 * bx1 + l1 * tail_bx1) + s1 * (h1 * bz1 + l1 * tail_bz1)
        bth2 = c2 * (h2 * bx2 + l2 * tail_bx2) + s2 * (h2 * bz2 + l2 * tail_bz2)
        tail_mx2, tail_mz2 = msx3, msz3
        tail_mx1, tail_mz1 = tail_mx2 + msx2, tail_mz2 + msz2
        tail_mx0, tail_mz0 = tail_mx1 + msx1, tail_mz1 + msz1
        lam_x0 = h0 * msx0 + l0 * tail_mx0
        lam_x1 = h1 * msx1 + l1 * tail_mx1
        lam_x2 = h2 * msx2 + l2 * tail_mx2
        lam_z0 = h0 * msz0 + l0 * tail_mz0
        lam_z1 = h1 * msz1 + l1 * tail_mz1
        lam_z2 = h2 * msz2 + l2 * tail_mz2
        isyy = isxx + iszz
        # Rod rotational inertia and gyroscopic terms gamma_b (rod b along u = (sin, -cos)).
        rho0, rho1, rho2 = self._rho
        rb, ux, uz = rho0, s0, -c0
        isxx += rb * uz * uz
        iszz += rb * ux * ux
        isyy += rb
        isxz -= rb * ux * uz
        y_theta0 = c0 * lam_z0 - s0 * lam_x0 - rb
        if rb != 0.0:
            om_rel = -d0
            om_y = wy + om_rel
            n_perp = uz * wx - ux * wz
            m_par = ux * wx + uz * wz
            bwx += -rb * om_rel * m_par * uz - rb * om_y * (ux * n_perp + wz)
            gy_b = rb * n_perp * m_par
            bwy += gy_b
            bwz += rb * om_rel * m_par * ux + rb * om_y * (wx - uz * n_perp)
            bth0 -= gy_b
        rb, ux, uz = rho1, s1, -c1
        isxx += rb * uz * uz
        iszz += rb * ux * ux
        isyy += rb
        isxz -= rb * ux * uz
        y_theta1 = c1 * lam_z1 - s1 * lam_x1 - rb
        if rb != 0.0:
            om_rel = -d1
            om_y = wy + om_rel
            n_perp = uz * wx - ux * wz
            m_par = ux * wx + uz * wz
            bwx += -rb * om_rel * m_par * uz - rb * om_y * (ux * n_perp + wz)
            gy_b = rb * n_perp * m_par
            bwy += gy_b
            bwz += rb * om_rel * m_par * ux + rb * om_y * (wx - uz * n_perp)
            bth1 -= gy_b
        rb, ux, uz = rho2, s2, -c2
        isxx += rb * uz * uz
        iszz += rb * ux * ux
        isyy += rb
        isxz -= rb * ux * uz
        y_theta2 = c2 * lam_z2 - s2 * lam_x2 - rb
        if rb != 0.0:
            om_rel = -d2
            om_y = wy + om_rel
            n_perp = uz * wx - ux * wz
            m_par = ux * wx + uz * wz
            bwx += -rb * om_rel * m_par * uz - rb * om_y * (ux * n_perp + wz)
            gy_b = rb * n_perp * m_par
            bwy += gy_b
            bwz += rb * om_rel * m_par * ux + rb * om_y * (wx - uz * n_perp)
            bth2 -= gy_b
        ixx, iyy, izz = self._platform_inertia_diag
        bwx += (izz - iyy) * wy * wz
        bwy += (ixx - izz) * wz * wx
        bwz += (iyy - ixx) * wx * wy
        mxx, myy, mzz, mxz = ixx + isxx, iyy + isyy, izz + iszz, isxz
        # Generalised forces. Gravity in the body frame.
        g = self._g
        gbx, gby, gbz = -g * r20, -g * r21, -g * r22
        fex, fey, fez = self._ext_force_tuple
        drag = self._drag
        fwx, fwy, fwz = fex - drag * vx, fey - drag * vy, fez - drag * vz
        # Wall contact at the tool.
        fcx = fcy = fcz = 0.0
        wall = self.wall
        if wall is not None:
            tool_wx = x[0] + r00 * tool_x + r02 * tool_z
            if tool_wx > wall.x_wall_m:
                tvx_b = wy * tool_z + tool_sdx
                tvy_b = wz * tool_x - wx * tool_z
                tvz_b = -wy * tool_x + tool_sdz
                tool_w = (
                    tool_wx,
                    x[1] + r10 * tool_x + r12 * tool_z,
                    x[2] + r20 * tool_x + r22 * tool_z,
                )
                tool_v = (
                    vx + r00 * tvx_b + r01 * tvy_b + r02 * tvz_b,
                    vy + r10 * tvx_b + r11 * tvy_b + r12 * tvz_b,
                    vz + r20 * tvx_b + r21 * tvy_b + r22 * tvz_b,
                )
                fwcx, fwcy, fwcz = wall.force_on_tool_3d(tool_w, tool_v)
                fcx = r00 * fwcx + r10 * fwcy + r20 * fwcz
                fcy = r01 * fwcx + r11 * fwcy + r21 * fwcz
                fcz = r02 * fwcx + r12 * fwcy + r22 * fwcz
        m_tot = self.total_mass_kg
        rvx = m_tot * gbx + r00 * fwx + r10 * fwy + r20 * fwz + fcx - bvx
        rvy = m_tot * gby + r01 * fwx + r11 * fwy + r21 * fwz + fcy - bvy
        rvz = self._thrust + m_tot * gbz + r02 * fwx + r12 * fwy + r22 * fwz + fcz - bvz
        tqx, tqy, tqz = self._torque_tuple
        gyro = self._gyro
        rwx = tqx - cz * gby - tool_z * fcy - gyro * wy - bwx
        rwy = tqy + cz * gbx - cx * gbz + tool_z * fcx - tool_x * fcz + gyro * wx - bwy
        rwz = tqz + cx * gby + tool_x * fcy - bwz
        jt1, jt2, jt3 = self._joint_torque_tuple
        d1, d2, d3 = self._damping_tuple
        jt1 -= d1 * qd1
        jt2 -= d2 * qd2
        jt3 -= d3 * qd3
        tau_theta = (jt1 - jt2, jt2 - jt3, jt3)
        g0, g1, g2 = gam
        rth0 = (tau_theta[0] + g0 * (c0 * gbx + s0 * gbz) + l0 * (c0 * fcx + s0 * fcz)
                - bth0)
        rth1 = (tau_theta[1] + g1 * (c1 * gbx + s1 * gbz) + l1 * (c1 * fcx + s1 * fcz)
                - bth1)
        rth2 = (tau_theta[2] + g2 * (c2 * gbx + s2 * gbz) + l2 * (c2 * fcx + s2 * fcz)
                - bth2)
        c01 = math.cos(q2)
        c12 = math.cos(q3)
        c02 = math.cos(q2 + q3)
        if self.on_ground:
            mu = self._mu_rows
            t1, t2, t3 = _solve_sym3(
                mu[0][0], mu[0][1] * c01, mu[0][2] * c02, mu[1][1], mu[1][2] * c12, mu[2][2],
                rth0, rth1, rth2,
            )
            return [0.0] * 13 + [qd1, qd2, qd3, t1, t2 - t1, t3 - t2]
        inv_m = 1.0 / m_tot
        # Eliminate the linear accelerations (body frame).
        rwx += cz * rvy * inv_m
        rwy -= (cz * rvx - cx * rvz) * inv_m
        rwz -= cx * rvy * inv_m
        rth0 -= g0 * (c0 * rvx + s0 * rvz) * inv_m
        rth1 -= g1 * (c1 * rvx + s1 * rvz) * inv_m
        rth2 -= g2 * (c2 * rvx + s2 * rvz) * inv_m
        # 2x2 block (w_x, w_z).
        kxx = mxx - cz * cz * inv_m
        kxz = mxz + cx * cz * inv_m
        kzz = mzz - cx * cx * inv_m
        det2 = kxx * kzz - kxz * kxz
        dwx = (kzz * rwx - kxz * rwz) / det2
        dwz = (kxx * rwz - kxz * rwx) / det2
        # 4x4 block (w_y, theta): eliminate w_y, then a symmetric 3x3 solve. The joint block
        # is (mu_ab - gamma_a gamma_b / m) cos(theta_a - theta_b), with constant coefficients.
        inv_k00 = 1.0 / (myy - (cx * cx + cz * cz) * inv_m)
        y0 = y_theta0 - g0 * (cz * c0 - cx * s0) * inv_m
        y1 = y_theta1 - g1 * (cz * c1 - cx * s1) * inv_m
        y2 = y_theta2 - g2 * (cz * c2 - cx * s2) * inv_m
        mr = self._mu_reduced
        y0k, y1k, y2k = y0 * inv_k00, y1 * inv_k00, y2 * inv_k00
        t1, t2, t3 = _solve_sym3(
            mr[0] - y0 * y0k,
            mr[3] * c01 - y0 * y1k,
            mr[4] * c02 - y0 * y2k,
            mr[1] - y1 * y1k,
            mr[5] * c12 - y1 * y2k,
            mr[2] - y2 * y2k,
            rth0 - y0k * rwy,
            rth1 - y1k * rwy,
            rth2 - y2k * rwy,
        )
        ycol = (y0, y1, y2)
        dwy = (rwy - ycol[0] * t1 - ycol[1] * t2 - ycol[2] * t3) * inv_k00
        # Linear acceleration: body frame, then world.
        mj_x = g0 * c0 * t1 + g1 * c1 * t2 + g2 * c2 * t3
        mj_z = g0 * s0 * t1 + g1 * s1 * t2 + g2 * s2 * t3
        abx = (rvx - dwy * cz - mj_x) * inv_m
        aby = (rvy - (dwz * cx - dwx * cz)) * inv_m
        abz = (rvz + dwy * cx - mj_z) * inv_m
        return [
            vx,
            vy,
            vz,
            -0.5 * (qx * wx + qy * wy + qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            r00 * abx + r01 * aby + r02 * abz,
            r10 * abx + r11 * aby + r12 * abz,
            r20 * abx + r21 * aby + r22 * abz,
            dwx,
            dwy,
            dwz,
            qd1,
            qd2,
            qd3,
            t1,
            t2 - t1,
            t3 - t2,
        ]

    def _settle_on_ground(self) -> None:
        x = self._xa
        yaw = float(euler_from_quaternion(x[3:7])[2])
        x[2] = 0.0
        x[3:7] = quaternion_from_euler(0.0, 0.0, yaw)
        x[7:13] = 0.0
        self._xl = x.tolist()

    def _tool_world_floats(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Tool position [m] and velocity [m/s] in the world frame (float closed form)."""
        (px, py, pz, qw, qx, qy, qz, vx, vy, vz, wx, wy, wz, q1, q2, q3, qd1, qd2, qd3) = self._xl
        s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
        r00 = 1.0 - s * (qy * qy + qz * qz)
        r01 = s * (qx * qy - qw * qz)
        r02 = s * (qx * qz + qw * qy)
        r10 = s * (qx * qy + qw * qz)
        r11 = 1.0 - s * (qx * qx + qz * qz)
        r12 = s * (qy * qz - qw * qx)
        r20 = s * (qx * qz - qw * qy)
        r21 = s * (qy * qz + qw * qx)
        r22 = 1.0 - s * (qx * qx + qy * qy)
        th1 = q1
        th2 = th1 + q2
        th3 = th2 + q3
        thd1 = qd1
        thd2 = thd1 + qd2
        thd3 = thd2 + qd3
        l1, l2, l3 = self._length_tuple
        s1, s2, s3 = math.sin(th1), math.sin(th2), math.sin(th3)
        c1, c2, c3 = math.cos(th1), math.cos(th2), math.cos(th3)
        mx, my, mz = self._mount_xyz
        tx = mx + l1 * s1 + l2 * s2 + l3 * s3
        ty = my
        tz = mz - l1 * c1 - l2 * c2 - l3 * c3
        # Body-frame tool velocity: w x s_tool + joint-driven velocity.
        bx = wy * tz - wz * ty + l1 * c1 * thd1 + l2 * c2 * thd2 + l3 * c3 * thd3
        by = wz * tx - wx * tz
        bz = wx * ty - wy * tx + l1 * s1 * thd1 + l2 * s2 * thd2 + l3 * s3 * thd3
        pos = (
            px + r00 * tx + r01 * ty + r02 * tz,
            py + r10 * tx + r11 * ty + r12 * tz,
            pz + r20 * tx + r21 * ty + r22 * tz,
        )
        vel = (
            vx + r00 * bx + r01 * by + r02 * bz,
            vy + r10 * bx + r11 * by + r12 * bz,
            vz + r20 * bx + r21 * by + r22 * bz,
        )
        return pos, vel

    def _tool_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool position [m] and velocity [m/s] in the world frame."""
        pos, vel = self._tool_world_floats()
        return np.array(pos), np.array(vel)

    @property
    def tool_force_world_n(self) -> np.ndarray:
        """Force of the wall on the tool [N, world] after the last step (a copy)."""
        return np.array(self._tool_force, dtype=float)

    @property
    def tool_force_floats(self) -> tuple[float, ...]:
        """:attr:`tool_force_world_n` as a tuple of floats, without the array."""
        return self._tool_force

    def _update_contact(self) -> None:
        if self.wall is None:
            self._tool_force = (0.0, 0.0, 0.0)
            self.contact_force_n = 0.0
            return
        pos_w, vel_w = self._tool_world_floats()
        force = self.wall.force_on_tool_3d(pos_w, vel_w)
        self._tool_force = (float(force[0]), float(force[1]), float(force[2]))
        self.contact_force_n = max(0.0, -force[0])

    def step(
        self,
        dt_s: float,
        thrust_n: float,
        torque_nm: Sequence[float],
        joint_torque_nm: Sequence[float],
        ext_force_world_n: Sequence[float] = (0.0, 0.0, 0.0),
        ext_torque_body_nm: Sequence[float] = (0.0, 0.0, 0.0),
        joint_disturbance_nm: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance one RK4 step of dt_s [s] with all inputs held.

        thrust_n [N] (clipped to [0, max_thrust_n]) along body z, torque_nm [N m] body
        torques (clipped to +-max_torque_nm), joint_torque_nm [N m]; ext_force_world_n [N]
        at the platform centre of mass (world), ext_torque_body_nm [N m] (body),
        joint_disturbance_nm [N m] added to the joint torques.
        """
        qp = self.quad_params
        self._thrust = min(qp.max_thrust_n, max(0.0, float(thrust_n)))
        lim0, lim1, lim2 = qp.max_torque_nm
        tq, et = torque_nm, ext_torque_body_nm
        self._torque_tuple = (
            min(lim0, max(-lim0, float(tq[0]))) + float(et[0]),
            min(lim1, max(-lim1, float(tq[1]))) + float(et[1]),
            min(lim2, max(-lim2, float(tq[2]))) + float(et[2]),
        )
        ef = ext_force_world_n
        self._ext_force_tuple = (float(ef[0]), float(ef[1]), float(ef[2]))
        jt, jd = joint_torque_nm, joint_disturbance_nm
        self._joint_torque_tuple = (
            float(jt[0]) + float(jd[0]), float(jt[1]) + float(jd[1]), float(jt[2]) + float(jd[2])
        )
        if self.on_ground and (
            self._thrust + self._ext_force_tuple[2] > self.total_mass_kg * self._g
        ):
            self.on_ground = False
        if self.use_closed_form:
            xl = rk4_step_floats(self._deriv_fast, self.t_s, self._xl, dt_s)
        else:
            xl = rk4_step(self._deriv_reference, self.t_s, self._xa, dt_s).tolist()
        # the norm as numpy's dot gives it (its rounding is not a plain float sum's)
        quat = np.array(xl[3:7])
        norm = math.sqrt(float(quat @ quat))
        xl[3] /= norm
        xl[4] /= norm
        xl[5] /= norm
        xl[6] /= norm
        self._xa = np.array(xl)
        self._xl = xl
        self.t_s += dt_s
        if self.ground and not self.on_ground and xl[2] <= 0.0:
            self.on_ground = True
            self._settle_on_ground()
        self._update_contact()

    # ---- outputs -----------------------------------------------------------------------

    def ee_position_world(self) -> np.ndarray:
        """Tool (end-effector) position in the world frame [m]."""
        return self._tool_world()[0]

    def ee_velocity_world(self) -> np.ndarray:
        """Tool velocity in the world frame [m/s]."""
        return self._tool_world()[1]

    def arm_base_position_world(self) -> np.ndarray:
        """Arm base joint position in the world frame [m]."""
        return self._xa[0:3] + self.rotation @ self.mount_offset_body_m

    def generalized_velocity(self) -> np.ndarray:
        """nu = (v world [m/s], w body [rad/s], q_dot [rad/s]) (9)."""
        return np.concatenate([self._xa[7:13], self._xa[16:19]])

    def mass_matrix(self) -> np.ndarray:
        """Floating-base mass matrix M (9x9) at the current state [SI]."""
        x = self._xa
        kin = self._kinematics(x[13:16], x[16:19])
        big, _ = self._mass_matrix_and_bias(self.rotation, x[10:13], x[16:19], kin)
        return big

    def kinetic_energy(self) -> float:
        """Kinetic energy 1/2 nu^T M nu of all bodies [J]."""
        nu = self.generalized_velocity()
        return 0.5 * float(nu @ self.mass_matrix() @ nu)

    def potential_energy(self) -> float:
        """Gravitational potential of all bodies relative to z = 0 plus wall elastic [J]."""
        x = self._xa
        kin = self._kinematics(x[13:16], x[16:19])
        z_points = x[2] + (self.rotation @ kin.com.T)[2]
        grav = self._g * (self._platform_mass * x[2] + float(self._point_masses @ z_points))
        elastic = 0.0
        if self.wall is not None:
            pen = float(self.ee_position_world()[0]) - self.wall.x_wall_m
            if pen > 0.0:
                elastic = 0.5 * self.wall.stiffness_n_m * pen * pen
        return grav + elastic

    def energy(self) -> float:
        """Total mechanical energy (kinetic + gravitational + wall elastic) [J]."""
        return self.kinetic_energy() + self.potential_energy()

    def linear_momentum(self) -> np.ndarray:
        """Total linear momentum in the world frame [kg m/s]."""
        return (self.mass_matrix() @ self.generalized_velocity())[0:3]

    def angular_momentum(self) -> np.ndarray:
        """Total angular momentum about the world origin, world frame [kg m^2/s]."""
        x = self._xa
        rot = self.rotation
        pos, vel, omega, qd = x[0:3], x[7:10], x[10:13], x[16:19]
        kin = self._kinematics(x[13:16], qd)
        total = np.cross(pos, self._platform_mass * vel) + rot @ (self._platform_inertia @ omega)
        points_w = pos + kin.com @ rot.T
        vel_b = np.cross(omega, kin.com) + kin.com_jac @ qd
        points_v = vel + vel_b @ rot.T
        total += (self._point_masses[:, None] * np.cross(points_w, points_v)).sum(axis=0)
        spin = np.einsum("kij,kj->ki", kin.link_inertia, omega + kin.link_rate).sum(axis=0)
        return np.asarray(total + rot @ spin)
