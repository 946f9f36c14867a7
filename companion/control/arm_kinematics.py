"""Planar n-link arm kinematics: forward map, Jacobian, its derivative, inverse (Eqs. 6-8).

Geometry (``docs/conventions.md``): joint angles ``q_i`` relative to the previous link,
absolute angles ``theta_i = q_1 + ... + q_i`` from the downward vertical, positive towards
+x (the wall). Task coordinates ``eta = (x, z, phi)`` in the arm base frame (x forward,
z up) with ``phi = theta_n`` the tool angle, so the Jacobian is square and
``det J = l1 l2 sin(q2)`` for three links: ``q = 0`` (hanging straight) is singular
(paper-notes item 12).

Plain floats and tuples: a 1 kHz loop on a Raspberry Pi cannot afford a numpy call per
3-vector.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, ...]
Mat = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


class SingularJacobianError(ValueError):
    """The Jacobian is (numerically) singular at the requested posture."""


def absolute_angles(q: Sequence[float]) -> list[float]:
    """``theta_i = q_1 + ... + q_i`` [rad]."""
    out: list[float] = []
    acc = 0.0
    for qi in q:
        acc += qi
        out.append(acc)
    return out


class PlanarArmKinematics:
    """Kinematics of a planar arm with link lengths ``lengths_m`` [m] (3 links for eta)."""

    def __init__(self, lengths_m: Sequence[float]) -> None:
        if len(lengths_m) != 3:
            raise ValueError("task space (x, z, phi) needs exactly three links")
        self.lengths = tuple(float(v) for v in lengths_m)
        self.lengths3: tuple[float, float, float] = (self.lengths[0], self.lengths[1], self.lengths[2])

    def forward(self, q: Sequence[float]) -> tuple[float, float, float]:
        """``eta = Map(q)`` (Eq. 6): ``(x [m], z [m], phi [rad])``."""
        l0, l1, l2 = self.lengths3
        t0 = 0.0 + q[0]  # absolute angles, summed as absolute_angles does
        t1 = t0 + q[1]
        t2 = t1 + q[2]
        x = 0.0 + l0 * math.sin(t0) + l1 * math.sin(t1) + l2 * math.sin(t2)
        z = 0.0 - l0 * math.cos(t0) - l1 * math.cos(t1) - l2 * math.cos(t2)
        return x, z, t2

    def jacobian(self, q: Sequence[float]) -> Mat:
        """``J(q)`` with ``eta_dot = J q_dot`` (Eq. 7); rows x, z, phi."""
        th = absolute_angles(q)
        lc = [length * math.cos(t) for length, t in zip(self.lengths, th, strict=True)]
        ls = [length * math.sin(t) for length, t in zip(self.lengths, th, strict=True)]
        jx2 = lc[2]
        jx1 = lc[1] + jx2
        jx0 = lc[0] + jx1
        jz2 = ls[2]
        jz1 = ls[1] + jz2
        jz0 = ls[0] + jz1
        return ((jx0, jx1, jx2), (jz0, jz1, jz2), (1.0, 1.0, 1.0))

    def jacobian_and_rate(self, q: Sequence[float], qd: Sequence[float]) -> tuple[Mat, Mat]:
        """``J(q)`` and ``J_dot(q, q_dot)`` (for Eq. 8, ``eta_ddot = J q_ddot + J_dot q_dot``)."""
        _, _, j, jd = self.task_state(q, qd)
        return j, jd

    def task_state(
        self, q: Sequence[float], qd: Sequence[float],
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], Mat, Mat]:
        """``eta`` (Eq. 6), ``eta_dot = J q_dot`` (Eq. 7), ``J`` and ``J_dot`` (Eq. 8) in one go.

        One set of sines and cosines for all four (the arm's 1 kHz task-space step); the
        values are those of :meth:`forward`, ``mat_vec(J, q_dot)`` and
        :meth:`jacobian_and_rate`.
        """
        l0, l1, l2 = self.lengths3
        t0 = 0.0 + q[0]
        t1 = t0 + q[1]
        t2 = t1 + q[2]
        w0 = 0.0 + qd[0]
        w1 = w0 + qd[1]
        w2 = w1 + qd[2]
        lc0, lc1, lc2 = l0 * math.cos(t0), l1 * math.cos(t1), l2 * math.cos(t2)
        ls0, ls1, ls2 = l0 * math.sin(t0), l1 * math.sin(t1), l2 * math.sin(t2)
        # d/dt (l cos th) = -l sin th th_dot, d/dt (l sin th) = l cos th th_dot
        dc0, dc1, dc2 = -ls0 * w0, -ls1 * w1, -ls2 * w2
        ds0, ds1, ds2 = lc0 * w0, lc1 * w1, lc2 * w2
        jx = (lc0 + lc1 + lc2, lc1 + lc2, lc2)
        jz = (ls0 + ls1 + ls2, ls1 + ls2, ls2)
        j = (jx, jz, (1.0, 1.0, 1.0))
        jd = ((dc0 + dc1 + dc2, dc1 + dc2, dc2), (ds0 + ds1 + ds2, ds1 + ds2, ds2), (0.0, 0.0, 0.0))
        pose = (0.0 + ls0 + ls1 + ls2, 0.0 - lc0 - lc1 - lc2, t2)
        v0, v1, v2 = qd[0], qd[1], qd[2]
        rate = (jx[0] * v0 + jx[1] * v1 + jx[2] * v2, jz[0] * v0 + jz[1] * v1 + jz[2] * v2, v0 + v1 + v2)
        return pose, rate, j, jd

    def inverse(self, x: float, z: float, phi: float, elbow: float = 1.0) -> tuple[float, float, float]:
        """Joint angles reaching ``(x, z, phi)``; ``elbow = +1`` picks ``q2 > 0``.

        Raises ``ValueError`` if the wrist point is out of reach.
        """
        l1, l2, l3 = self.lengths
        wx = x - l3 * math.sin(phi)
        wz = z + l3 * math.cos(phi)
        c2 = (wx * wx + wz * wz - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if c2 > 1.0 + 1e-12 or c2 < -1.0 - 1e-12:
            raise ValueError(f"target ({x:.3f}, {z:.3f}) m with tool angle {phi:.3f} rad is out of reach")
        q2 = math.copysign(math.acos(max(-1.0, min(1.0, c2))), elbow)
        th1 = math.atan2(wx, -wz) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        return th1, q2, phi - th1 - q2


def solve3(a: Mat, b: Sequence[float], min_abs_det: float = 1e-9) -> tuple[float, float, float]:
    """Solve the 3x3 system ``a x = b`` by Cramer's rule (floats; raises if singular)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if abs(det) < min_abs_det:
        raise SingularJacobianError(f"singular 3x3 system (det = {det:.3e})")
    b0, b1, b2 = b
    inv = 1.0 / det
    x0 = (b0 * c00 + b1 * (a02 * a21 - a01 * a22) + b2 * (a01 * a12 - a02 * a11)) * inv
    x1 = (b0 * c01 + b1 * (a00 * a22 - a02 * a20) + b2 * (a02 * a10 - a00 * a12)) * inv
    x2 = (b0 * c02 + b1 * (a01 * a20 - a00 * a21) + b2 * (a00 * a11 - a01 * a10)) * inv
    return x0, x1, x2


def inverse3(a: Mat, min_abs_det: float = 1e-9) -> Mat:
    """Inverse of a 3x3 matrix by cofactors (floats; raises if singular)."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00 = a11 * a22 - a12 * a21
    c01 = a12 * a20 - a10 * a22
    c02 = a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if abs(det) < min_abs_det:
        raise SingularJacobianError(f"singular 3x3 matrix (det = {det:.3e})")
    k = 1.0 / det
    return (
        (c00 * k, (a02 * a21 - a01 * a22) * k, (a01 * a12 - a02 * a11) * k),
        (c01 * k, (a00 * a22 - a02 * a20) * k, (a02 * a10 - a00 * a12) * k),
        (c02 * k, (a01 * a20 - a00 * a21) * k, (a00 * a11 - a01 * a10) * k),
    )


def mat_vec(a: Mat, v: Sequence[float]) -> tuple[float, float, float]:
    """``a v`` for a 3x3 matrix."""
    return (
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    )


def mat_t_vec(a: Mat, v: Sequence[float]) -> tuple[float, float, float]:
    """``a^T v`` for a 3x3 matrix (joint torques ``J^T F``, Eq. 9)."""
    return (
        a[0][0] * v[0] + a[1][0] * v[1] + a[2][0] * v[2],
        a[0][1] * v[0] + a[1][1] * v[1] + a[2][1] * v[2],
        a[0][2] * v[0] + a[1][2] * v[1] + a[2][2] * v[2],
    )
