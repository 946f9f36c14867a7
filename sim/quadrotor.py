"""Rigid-body quadrotor plant (Fang & Mao 2024, Section 3.1, Eqs. 1-4, full nonlinear form).

The plant integrates the full Newton-Euler rigid body, not the small-angle Eqs. 3-4:

* translation (world frame, Eq. 1 with the full rotation matrix of Eq. 2)
  ``m p_ddot = T R e3 - m g e3 - c_d p_dot + f_ext``;
* attitude as a unit quaternion (body -> world), ``q_dot = 1/2 q (x) (0, w)``;
* rotation (body frame, Euler's equations) with the optional rotor gyroscopic term of
  Eq. 4, ``I w_dot = tau + tau_ext - w x (I w) - w x (J_r Omega e3)``
  (paper-notes erratum 9: J_r and Omega are not given; both default to zero).

Frames follow docs/conventions.md: world x forward, y left, z up; body FLU; Z-Y-X Euler
angles with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, so a positive pitch tilts the thrust
towards +x. The state is integrated with fixed-step RK4 on plain floats (inputs held over
the step); the quaternion is renormalised after each step.

Ground: with ``ground=True`` the plane z = 0 supports the vehicle. A vehicle on the ground
is held still, level, at its yaw, until the vertical component of thrust plus external
force exceeds its weight; a vehicle that reaches z <= 0 in flight lands (velocity, body
rates, roll and pitch set to zero). This idealised landing gear is enough for take-off and
landing phases of a scenario.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.sim.integrators import rk4_step_floats

__all__ = [
    "QuadrotorParams",
    "QuadrotorPlant",
    "body_rate_from_euler_rate",
    "euler_floats_from_quaternion",
    "euler_from_quaternion",
    "euler_from_rotation",
    "euler_rate_from_body_rate",
    "quaternion_from_euler",
    "rotation_from_euler",
    "rotation_from_quaternion",
]


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the quadrotor (Section 5.1 defaults).

    mass_kg: rigid-body mass m [kg]. inertia_kg_m2: principal moments (Ixx, Iyy, Izz)
    [kg m^2]. rotor_inertia_kg_m2: rotor inertia J_r [kg m^2] and rotor_speed_rad_s: the
    residual rotor speed Omega [rad/s] of the gyroscopic term (Eq. 4). gravity_m_s2: g
    [m/s^2]. linear_drag_n_s_m: linear translational drag [N s/m]. max_thrust_n: collective
    thrust limit [N] (thrust is clipped to [0, max]). max_torque_nm: |torque| limits about
    body x, y, z [N m].
    """

    mass_kg: float = 2.32
    inertia_kg_m2: tuple[float, float, float] = (0.032, 0.032, 0.048)
    rotor_inertia_kg_m2: float = 0.0
    rotor_speed_rad_s: float = 0.0
    gravity_m_s2: float = 9.8
    linear_drag_n_s_m: float = 0.0
    max_thrust_n: float = 60.0
    max_torque_nm: tuple[float, float, float] = (2.0, 2.0, 1.0)


# --------------------------------------------------------------------------------------
# Attitude helpers (Z-Y-X Euler, R = Rz(yaw) Ry(pitch) Rx(roll), body -> world)
# --------------------------------------------------------------------------------------


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (paper Eq. 2); rad."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def euler_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of a body-to-world rotation matrix, pitch in [-pi/2, pi/2]."""
    r = np.asarray(rotation, dtype=float)
    sin_pitch = min(1.0, max(-1.0, -float(r[2, 0])))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    pitch = math.asin(sin_pitch)
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return np.array([roll, pitch, yaw])


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """Unit quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll); angles in rad."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )


def rotation_from_quaternion(quat: Sequence[float] | np.ndarray) -> np.ndarray:
    """Body-to-world rotation matrix of a quaternion (w, x, y, z); normalised on the fly."""
    w, x, y, z = map(float, quat)
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
        ]
    )


def euler_from_quaternion(quat: Sequence[float] | np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of a quaternion (w, x, y, z), Z-Y-X convention."""
    w, x, y, z = map(float, quat)
    return np.array(euler_floats_from_quaternion(w, x, y, z))


def euler_floats_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`euler_from_quaternion` on floats: (roll, pitch, yaw) [rad] as a tuple."""
    n2 = w * w + x * x + y * y + z * z
    s = 2.0 / n2
    r20 = s * (x * z - w * y)
    r21 = s * (y * z + w * x)
    r22 = 1.0 - s * (x * x + y * y)
    r10 = s * (x * y + w * z)
    r00 = 1.0 - s * (y * y + z * z)
    return (math.atan2(r21, r22), math.asin(min(1.0, max(-1.0, -r20))), math.atan2(r10, r00))


def euler_rate_from_body_rate(
    attitude_rad: Sequence[float] | np.ndarray, body_rate_rad_s: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Exact Z-Y-X Euler-angle rates [rad/s] from body rates (p, q, r) [rad/s].

    Singular at pitch = +-pi/2 (gimbal lock).
    """
    roll, pitch = float(attitude_rad[0]), float(attitude_rad[1])
    p, q, r = map(float, body_rate_rad_s)
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    return np.array(
        [p + (sr * q + cr * r) * tp, cr * q - sr * r, (sr * q + cr * r) / cp]
    )


def body_rate_from_euler_rate(
    attitude_rad: Sequence[float] | np.ndarray, euler_rate_rad_s: Sequence[float] | np.ndarray
) -> np.ndarray:
    """Body rates (p, q, r) [rad/s] from Z-Y-X Euler-angle rates [rad/s] (exact)."""
    roll, pitch = float(attitude_rad[0]), float(attitude_rad[1])
    droll, dpitch, dyaw = (float(v) for v in euler_rate_rad_s)
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return np.array(
        [droll - sp * dyaw, cr * dpitch + sr * cp * dyaw, -sr * dpitch + cr * cp * dyaw]
    )


def _clip(value: float, limit: float) -> float:
    return min(limit, max(-limit, value))


# --------------------------------------------------------------------------------------
# Plant
# --------------------------------------------------------------------------------------


class QuadrotorPlant:
    """Simulated quadrotor rigid body (thrust + body torques in, full state out).

    State: position [m] and velocity [m/s] in the world frame, attitude quaternion
    (body -> world), body rates [rad/s]. ``step`` advances time by one RK4 step.
    """

    def __init__(
        self,
        params: QuadrotorParams | None = None,
        position_m: Sequence[float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        ground: bool = True,
    ) -> None:
        self.params = params if params is not None else QuadrotorParams()
        self.ground = ground
        self.t_s = 0.0
        p = self.params
        self._mass = p.mass_kg
        self._ixx, self._iyy, self._izz = (float(v) for v in p.inertia_kg_m2)
        self._gyro = p.rotor_inertia_kg_m2 * p.rotor_speed_rad_s
        self._g = p.gravity_m_s2
        self._drag = p.linear_drag_n_s_m
        self._x: list[float] = [0.0] * 13
        # Held inputs: thrust, torque (3), external world force (3), external body torque (3).
        self._inputs: tuple[float, ...] = (0.0,) * 10
        self.on_ground = False
        self.set_state(position_m=position_m, attitude_rad=(0.0, 0.0, yaw_rad))

    # ---- state access ----------------------------------------------------------------

    def set_state(
        self,
        position_m: Sequence[float] | None = None,
        velocity_m_s: Sequence[float] | None = None,
        attitude_rad: Sequence[float] | None = None,
        body_rate_rad_s: Sequence[float] | None = None,
        t_s: float | None = None,
    ) -> None:
        """Overwrite parts of the state (m, m/s, rad Z-Y-X, rad/s, s); others are kept.

        With ground enabled, a state at z <= 0 with zero vertical velocity is on the ground.
        """
        x = self._x
        if position_m is not None:
            x[0:3] = [float(v) for v in position_m]
        if velocity_m_s is not None:
            x[3:6] = [float(v) for v in velocity_m_s]
        if attitude_rad is not None:
            x[6:10] = list(quaternion_from_euler(*(float(v) for v in attitude_rad)))
        if body_rate_rad_s is not None:
            x[10:13] = [float(v) for v in body_rate_rad_s]
        if t_s is not None:
            self.t_s = float(t_s)
        self.on_ground = self.ground and x[2] <= 0.0 and x[5] <= 0.0
        if self.on_ground:
            self._settle_on_ground()

    @property
    def position_m(self) -> np.ndarray:
        """Position of the body origin (centre of mass) in the world frame [m]."""
        return np.array(self._x[0:3])

    @property
    def velocity_m_s(self) -> np.ndarray:
        """Velocity in the world frame [m/s]."""
        return np.array(self._x[3:6])

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude quaternion (w, x, y, z), body -> world."""
        return np.array(self._x[6:10])

    @property
    def rotation(self) -> np.ndarray:
        """Body-to-world rotation matrix (3x3)."""
        return rotation_from_quaternion(self._x[6:10])

    @property
    def attitude_rad(self) -> np.ndarray:
        """(roll, pitch, yaw) [rad], Z-Y-X, R = Rz Ry Rx."""
        return euler_from_quaternion(self._x[6:10])

    @property
    def body_rate_rad_s(self) -> np.ndarray:
        """Body angular rates (p, q, r) about body x, y, z [rad/s]."""
        return np.array(self._x[10:13])

    @property
    def euler_rate_rad_s(self) -> np.ndarray:
        """Z-Y-X Euler-angle rates [rad/s], exact conversion from the body rates."""
        return euler_rate_from_body_rate(self.attitude_rad, self._x[10:13])

    @property
    def acceleration_m_s2(self) -> np.ndarray:
        """World acceleration [m/s^2] at the current state with the last step's inputs."""
        d = self._deriv(self.t_s, self._x)
        return np.array(d[3:6])

    def kinetic_energy(self) -> float:
        """Translational + rotational kinetic energy [J]."""
        x = self._x
        v2 = x[3] ** 2 + x[4] ** 2 + x[5] ** 2
        rot = self._ixx * x[10] ** 2 + self._iyy * x[11] ** 2 + self._izz * x[12] ** 2
        return 0.5 * (self._mass * v2 + rot)

    def body_angular_momentum(self) -> np.ndarray:
        """Angular momentum I w in the body frame [kg m^2/s] (rigid body only)."""
        x = self._x
        return np.array([self._ixx * x[10], self._iyy * x[11], self._izz * x[12]])

    # ---- dynamics ----------------------------------------------------------------------

    def _deriv(self, _t: float, x: Sequence[float]) -> list[float]:
        """State derivative for the held inputs (thrust, torques, external wrench)."""
        thrust, tx, ty, tz, fx, fy, fz, ex, ey, ez = self._inputs
        _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = x
        s = 2.0 / (qw * qw + qx * qx + qy * qy + qz * qz)
        m = self._mass
        inv_m = 1.0 / m
        drag = self._drag
        # Thrust along body z: third column of R.
        ax = (thrust * s * (qx * qz + qw * qy) + fx - drag * vx) * inv_m
        ay = (thrust * s * (qy * qz - qw * qx) + fy - drag * vy) * inv_m
        az = (thrust * (1.0 - s * (qx * qx + qy * qy)) + fz - drag * vz) * inv_m - self._g
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        gyro = self._gyro
        dwx = (tx + ex + (iyy - izz) * wy * wz - gyro * wy) / ixx
        dwy = (ty + ey + (izz - ixx) * wx * wz + gyro * wx) / iyy
        dwz = (tz + ez + (ixx - iyy) * wx * wy) / izz
        return [
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            -0.5 * (qx * wx + qy * wy + qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy + qz * wx - qx * wz),
            0.5 * (qw * wz + qx * wy - qy * wx),
            dwx,
            dwy,
            dwz,
        ]

    def _settle_on_ground(self) -> None:
        """Rest on the ground: z = 0, zero velocity and rates, level at the current yaw."""
        x = self._x
        yaw = euler_from_quaternion(x[6:10])[2]
        x[2] = 0.0
        x[3:6] = [0.0, 0.0, 0.0]
        x[6:10] = list(quaternion_from_euler(0.0, 0.0, float(yaw)))
        x[10:13] = [0.0, 0.0, 0.0]

    def step(
        self,
        dt_s: float,
        thrust_n: float,
        torque_nm: Sequence[float],
        ext_force_world_n: Sequence[float] = (0.0, 0.0, 0.0),
        ext_torque_body_nm: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance one RK4 step of dt_s [s] with thrust [N] and body torques [N m] held.

        Thrust is clipped to [0, max_thrust_n], torques to +-max_torque_nm. The external
        force [N] is in the world frame and acts at the centre of mass; the external torque
        [N m] is in the body frame.
        """
        p = self.params
        thrust = min(p.max_thrust_n, max(0.0, float(thrust_n)))
        lim = p.max_torque_nm
        self._inputs = (
            thrust,
            _clip(float(torque_nm[0]), lim[0]),
            _clip(float(torque_nm[1]), lim[1]),
            _clip(float(torque_nm[2]), lim[2]),
            float(ext_force_world_n[0]),
            float(ext_force_world_n[1]),
            float(ext_force_world_n[2]),
            float(ext_torque_body_nm[0]),
            float(ext_torque_body_nm[1]),
            float(ext_torque_body_nm[2]),
        )
        if self.on_ground:
            # The ground pushes back as long as it has to; take off only if the net
            # vertical force on the level vehicle points up.
            if thrust + self._inputs[6] <= self._mass * self._g:
                self.t_s += dt_s
                return
            self.on_ground = False
        x = rk4_step_floats(self._deriv, self.t_s, self._x, dt_s)
        n = math.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        x[6] /= n
        x[7] /= n
        x[8] /= n
        x[9] /= n
        self._x = x
        self.t_s += dt_s
        if self.ground and x[2] <= 0.0:
            self.on_ground = True
            self._settle_on_ground()
