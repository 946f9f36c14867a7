"""Discrete-time stability margin of the arm's closed loop (controller + plant, sampled).

The inner loop runs at a fixed period ``T`` with the torque held (zero-order hold) while
the plant moves. Its small-signal behaviour about an operating point is the one-period
map ``x[k+1] = Phi x[k]`` of the sampled closed loop, with ``x`` the plant state
``(q, q_dot)`` and the impedance filter states. ``Phi`` is obtained here by central
finite differences of the real thing: the controller object (``companion.control``) and
the simulated plant (``companion.sim.arm``, nominal parameters), one period each.

The loop is stable iff the spectral radius ``rho(Phi) < 1``. An eigenvalue near ``-1``
is a mode that flips sign every period: the step-to-step torque alternation. The margin
reported is ``1 - rho`` over the fast modes, and the eigenvalue of largest magnitude with
a negative real part (``alternation``), whose magnitude is the step-to-step gain of the
flipping mode (0 = no alternating mode).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.control.arm_controller import ArmController, ArmMeasurement, ArmReference, ArmSpace
from companion.control.impedance import ImpedanceOuterLoop
from companion.control.variants import ControllerVariant
from companion.profiles.profile import StudyProfile
from companion.sim.arm import ArmParams, ArmPlant
from companion.sim.contact import WallContact
from companion.study import builders


@dataclass(frozen=True)
class LoopMargin:
    """Eigen-analysis of the one-period map about an operating point."""

    rate_hz: float
    space: str
    spectral_radius: float
    alternation: float  # |lambda| of the most negative-real eigenvalue (0 if none)
    eigenvalues: tuple[complex, ...]

    @property
    def margin(self) -> float:
        return 1.0 - self.spectral_radius


def _impedance_state(imp: ImpedanceOuterLoop) -> list[float]:
    t, i = imp._target, imp._impedance
    return [t.y, t._u_prev, i.y, i.y_dot, i._u_prev]


def _set_impedance_state(imp: ImpedanceOuterLoop, x: list[float]) -> None:
    t, i = imp._target, imp._impedance
    t.y, t._u_prev, i.y, i.y_dot, i._u_prev = x


class _Loop:
    """Controller + nominal plant + (in contact) the impedance loop, one period per call."""

    def __init__(self, profile: StudyProfile, variant: ControllerVariant, contact: bool,
                 force_n: float) -> None:
        sc = profile.scenario
        assert sc.approach is not None
        self.profile = profile
        self.ctl: ArmController = builders.build_arm_controller(profile, variant)
        self.imp = builders.build_impedance(profile)
        nominal = ArmParams(
            link_masses_kg=profile.vehicle.arm.link_masses_kg,
            link_lengths_m=profile.vehicle.arm.link_lengths_m,
            tool_mass_kg=profile.plant.tool_mass_kg,
            gravity_m_s2=profile.vehicle.platform.gravity_m_s2,
        )
        self.wall_x = sc.approach.target[0]
        wall = WallContact(self.wall_x, profile.plant.wall_stiffness_n_m, profile.plant.wall_damping_n_s_m)
        q0 = self.ctl.kinematics.inverse(*sc.approach.target)
        self.plant = ArmPlant(nominal, q0=q0, wall=wall if contact else None)
        self.contact = contact
        self.force_n = force_n
        self.q_goal = q0
        self.target = sc.approach.target
        self.dt = 1.0 / profile.arm.rate_hz
        physics_hz = max(sc.physics_rate_hz, profile.arm.rate_hz)
        self.n_phys = builders.integer_ratio(physics_hz, profile.arm.rate_hz, "arm.rate_hz")
        self.imp.reset()

    def state(self) -> np.ndarray:
        q, qd = self.plant.joint_state()
        extra = _impedance_state(self.imp) if self.contact else []
        return np.array([*q, *qd, *extra])

    def set_state(self, x: np.ndarray) -> None:
        self.plant.set_state(x[0:3].tolist(), x[3:6].tolist())
        if self.contact:
            _set_impedance_state(self.imp, [float(v) for v in x[6:]])

    def step(self) -> None:
        q, qd = self.plant.joint_state()
        fm = self.plant.contact_force_n
        if self.contact:
            x_d, xd_d, xdd_d = self.imp.step(self.wall_x, self.force_n, 0.0, fm)
            ref = ArmReference(ArmSpace.TASK, (x_d, self.target[1], self.target[2]),
                               (xd_d, 0.0, 0.0), (xdd_d, 0.0, 0.0))
        else:
            ref = ArmReference(ArmSpace.JOINT, self.q_goal, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        tau = self.ctl.step(self.dt, ref, ArmMeasurement(q, qd, fm)).torque_nm
        h = self.dt / self.n_phys
        for _ in range(self.n_phys):
            self.plant.step(h, tau)


def _advance(loop: _Loop, x: np.ndarray) -> np.ndarray:
    trial = copy.deepcopy(loop)
    trial.set_state(x)
    trial.step()
    return trial.state()


def _jacobian(loop: _Loop, x0: np.ndarray) -> np.ndarray:
    """Central differences of the one-period map at ``x0``."""
    n = x0.size
    scale = np.array([1e-7] * 3 + [1e-5] * 3 + [1e-8] * (n - 6))
    phi = np.zeros((n, n))
    for j in range(n):
        up, down = x0.copy(), x0.copy()
        up[j] += scale[j]
        down[j] -= scale[j]
        phi[:, j] = (_advance(loop, up) - _advance(loop, down)) / (2.0 * scale[j])
    return phi


def arm_loop_margin(profile: StudyProfile, contact: bool = True,
                    variant: ControllerVariant = ControllerVariant.NGFTSMC,
                    settle_s: float = 3.0, force_n: float | None = None) -> LoopMargin:
    """Linearise the sampled arm loop at the paper-arm hold (``contact``) or the approach's
    end posture (joint space) and return its eigenvalues (see module docstring)."""
    force = profile.scenario.contact.force_n if force_n is None else force_n
    loop = _Loop(profile, variant, contact, force)
    if contact:
        for _ in range(round(settle_s / loop.dt)):  # near the operating point
            loop.step()
        before = loop.state()
        loop.step()
        x0 = 0.5 * (before + loop.state())  # the middle of a period-2 cycle, if there is one
        loop.set_state(x0)
    else:  # the joint reference itself, at rest
        x0 = np.array([*loop.q_goal, 0.0, 0.0, 0.0])
        loop.set_state(x0)
    phi = _jacobian(loop, x0)
    # the settled state may sit on a limit cycle of an unstable loop: Newton on the fixed
    # point x = F(x) puts the linearisation at the true equilibrium
    for _ in range(20):
        fx = _advance(loop, x0)
        dx = np.linalg.solve(phi - np.eye(x0.size), fx - x0)
        x0 = x0 - dx
        phi = _jacobian(loop, x0)
        if np.max(np.abs(dx)) < 1e-12:
            break
    residual = float(np.max(np.abs(_advance(loop, x0) - x0)))
    if residual > 1e-9:
        raise ArithmeticError(f"no equilibrium found (one-period residual {residual:.2e})")
    eig = np.linalg.eigvals(phi)
    rho = float(np.max(np.abs(eig)))
    negative = [abs(v) for v in eig if v.real < 0.0]
    return LoopMargin(profile.arm.rate_hz, "task" if contact else "joint", rho,
                      max(negative) if negative else 0.0, tuple(complex(v) for v in eig))


def summary(m: LoopMargin) -> dict[str, Any]:
    d = dataclasses.asdict(m)
    d["eigenvalues"] = [[v.real, v.imag] for v in m.eigenvalues]
    d["margin"] = m.margin
    return d
