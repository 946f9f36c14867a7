"""Arm inner loop: NGFTSMC (+ RBFNN) in joint space (approach) and task space (contact).

Paper Eqs. 41-54. Task space, with ``e = eta - eta_d`` (``= -vartheta``, Eq. 41):

    s = e_dot + lambda1 e + rho1 sig(e)^(zeta1/varsigma1)                 (Eq. 42, s = -r)
    eta_r_dot  = eta_d_dot  - lambda1 e - rho1 sig(e)^p                    (erratum 5)
    eta_r_ddot = eta_d_ddot - (lambda1 + rho1 p |e|^(p-1)) e_dot
    Delta = B_eta eta_r_ddot + H_eta eta_r_dot + V_eta + F_c               (Eq. 44, erratum 5)
    F_eta = Delta_hat - K(s),   tau = J^T F_eta                            (Eq. 49, Eq. 9)

``J^T Delta`` is evaluated in joint space without forming ``B_eta``:
``J^T Delta = B q_r_ddot + H q_r_dot + V + J^T F_c`` with ``q_r_dot = J^-1 eta_r_dot`` and
``q_r_ddot = J^-1 (eta_r_ddot - J_dot q_r_dot)``. The joint-space law for the approach is
the same with ``J = I``; it keeps the arm away from the singular start posture
(paper-notes item 12).

Variants (``ArmVariant``):

* ``ngftsmc``: ``Delta_hat`` is the nominal model (equivalent control).
* ``rbfnn-paper``: ``Delta_hat = W^T h(X)`` replaces the model, exactly as printed:
  ``X = (vartheta, vartheta_dot, eta_d, eta_d_dot, eta_d_ddot)`` (15 inputs), Table 1
  centres and ``Gamma = 0.01``, zero initial weights, ``W_dot = Gamma h r^T`` (Eq. 54).
* ``rbfnn``: the network learns the *residual* joint torque on top of the nominal law,
  inputs normalised to the centres, a bias unit, projection and a dead zone. Its input is
  the posture ``q`` alone: the mismatch that matters (link weights, an unmodelled tool) is
  a function of posture, and velocity or acceleration inputs made the output follow the
  fast contact reference. It learns
  in free motion and holds its weights while the measured contact force exceeds
  ``freeze_above_force_n``: in contact the impedance loop owns the force, and learning on
  the wall's response would put a second integrator into that loop. Its update
  ``W_dot = -Gamma h (J^-1 s)^T`` follows from ``L = 1/2 s^T B_eta s + 1/2 tr(W~^T Gamma^-1 W~)``
  with the network output in joint-torque space. With ``freeze_average_s`` > 0 the
  weights frozen at the contact are their running mean over that time constant, not the
  last sample: the posture-dependent mismatch the network is for (a tool's weight) is
  slow, while a joint disturbance of 5-10 Hz, which the weights follow while learning,
  froze as a wrong bias at the touch (8x the plain law's force error at 0.025 N m, 10 Hz).
  (Learning on a low-passed ``s`` instead made the adaptation loop diverge.)

Inertia-shaped reaching (``ArmGains.inertia_scaled_reaching``, an addition to the paper;
the ``ngftsmc`` and ``rbfnn`` gains of ``config/gains.yaml`` use it): Eq. 49's ``K`` is
diagonal in task space, but the plant's ``B_eta`` is not, so the sampled loop
``s[k+1] ~ (I - T B_eta^-1 K) s[k]`` has an eigenvalue of ``B_eta^-1 K`` far above the
per-axis ``kappa_i / B_ii`` the gains were sized with (the light wrist couples to the
other joints): at 1 kHz the nominal loop had an eigenvalue near -3.8 and settled into a
period-2 torque alternation (0.2-0.35 N m per step) limited only by the reaching law's
fractional power. With ``K = B_eta(q) K_a(s)`` and ``K_a`` in 1/s the law reads

    F_eta = B_eta (eta_r_ddot - K_a(s)) + H_eta eta_r_dot + V_eta + F_c,

so ``K_a`` is simply subtracted from the reference acceleration (``J^T B_eta K_a =
B J^-1 K_a``: no extra model evaluation) and every axis sees ``s_dot = -K_a(s)``; in
discrete time ``(lambda + kappa) T < 2`` with ``lambda``, ``kappa`` the slopes of the
surface and of ``K_a`` at zero. ``companion.study.stability`` measures the eigenvalues of
the sampled closed loop (controller + plant) to check it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.control.arm_kinematics import (
    Mat,
    PlanarArmKinematics,
    inverse3,
    mat_t_vec,
    mat_vec,
)
from companion.control.arm_model import ArmModel
from companion.control.rbf_network import (
    AdaptationGains,
    RBFNetwork,
    diagonal_centres,
    random_centres,
)
from companion.control.sliding_mode import AxisLaw, ReachingGains, SurfaceGains
from companion.control.variants import ControllerVariant

ArmVariant = ControllerVariant


class ArmSpace(enum.Enum):
    JOINT = "joint"
    TASK = "task"


Triple = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ArmGains:
    """Per-axis gains: joint space (rad) and task space (x [m], z [m], phi [rad])."""

    joint_surface: tuple[SurfaceGains, SurfaceGains, SurfaceGains]
    joint_reaching: tuple[ReachingGains, ReachingGains, ReachingGains]
    task_surface: tuple[SurfaceGains, SurfaceGains, SurfaceGains]
    task_reaching: tuple[ReachingGains, ReachingGains, ReachingGains]
    torque_limit_nm: Triple = (18.0, 18.0, 18.0)
    # True: the reaching gains are accelerations [1/s] and K(s) is shaped by the nominal
    # inertia (see ArmController.step); False: forces/torques as Eq. 49 prints them.
    inertia_scaled_reaching: bool = False


@dataclass(frozen=True, slots=True)
class ResidualNetworkConfig:
    """The ``rbfnn`` variant's network: joint-torque residual (see module docstring)."""

    centres: int = 24
    width: float = 2.0
    seed: int = 7
    adaptation: AdaptationGains = field(
        default_factory=lambda: AdaptationGains(
            learning_rate=20.0, leakage=0.0, max_weight_norm=20.0, dead_zone=1e-4
        )
    )
    posture_centre_rad: Triple = (0.46, 0.79, 0.31)
    posture_scale_rad: float = 1.0
    freeze_above_force_n: float = 0.05
    # learning stops with the weights averaged over this time constant [s] (0 = as they
    # are at that tick): see the module docstring
    freeze_average_s: float = 0.0


@dataclass(frozen=True, slots=True)
class PaperNetworkConfig:
    """The ``rbfnn-paper`` variant: Table 1 layout (``c = -2..2``, ``b = 5``, ``Gamma = 0.01``)."""

    centre_values: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    width: float = 5.0
    learning_rate: float = 0.01


@dataclass(frozen=True, slots=True)
class ArmReference:
    """Desired motion: joint angles [rad] (``space = JOINT``) or eta = (x, z, phi) (``TASK``)."""

    space: ArmSpace
    position: Triple
    velocity: Triple
    acceleration: Triple


@dataclass(frozen=True, slots=True)
class ArmMeasurement:
    """Joint angles [rad], rates [rad/s] and the measured contact force along x [N, pushing > 0]."""

    q: Triple
    qd: Triple
    contact_force_n: float = 0.0
    gravity_xz: tuple[float, float] | None = None  # gravity in the arm plane [m/s^2]
    # None: the base is held against joint 1's reaction (the platform law cancels it). A
    # pitch inertia [kg m^2]: the body turns freely at the arm's rate (the autopilot flies
    # on its own), and the law's inertia is the reduced one (ArmModel.free_base_inertial_correction)
    free_base_inertia_kg_m2: float | None = None


@dataclass(frozen=True, slots=True)
class ArmCommand:
    """Joint torques [N m] and diagnostics of the step."""

    torque_nm: Triple
    sliding: Triple
    error: Triple
    network_torque_nm: Triple = (0.0, 0.0, 0.0)
    saturated: bool = False


def _axis_laws(surfaces: Sequence[SurfaceGains], reachings: Sequence[ReachingGains]
               ) -> tuple[AxisLaw, AxisLaw, AxisLaw]:
    x, z, phi = (AxisLaw(g, r) for g, r in zip(surfaces, reachings, strict=True))
    return x, z, phi


@dataclass(slots=True)
class _Networks:
    residual: RBFNetwork | None = None
    paper_joint: RBFNetwork | None = None
    paper_task: RBFNetwork | None = None


class ArmController:
    """NGFTSMC (+RBFNN) inner loop; one ``step`` per control period (pure, no clock)."""

    _average_s = 0.0

    def __init__(
        self,
        model: ArmModel,
        gains: ArmGains,
        variant: ArmVariant = ArmVariant.NGFTSMC,
        residual: ResidualNetworkConfig | None = None,
        paper: PaperNetworkConfig | None = None,
    ) -> None:
        self.model = model
        self.kinematics = PlanarArmKinematics(model.params.link_lengths_m)
        self.gains = gains
        self.variant = variant
        self._joint_laws = _axis_laws(gains.joint_surface, gains.joint_reaching)
        self._task_laws = _axis_laws(gains.task_surface, gains.task_reaching)
        self._nets = _Networks()
        self._w_average: list[list[float]] | None = None  # rows of the running mean
        self._learning = True
        if variant is ArmVariant.RBFNN:
            cfg = residual or ResidualNetworkConfig()
            self._freeze_force_n = cfg.freeze_above_force_n
            self._average_s = cfg.freeze_average_s
            scale = np.full(3, cfg.posture_scale_rad)
            offset = np.array(cfg.posture_centre_rad)
            self._nets.residual = RBFNetwork(
                random_centres(cfg.centres, 3, cfg.seed), cfg.width, 3, cfg.adaptation,
                input_offset=offset, input_scale=scale, bias_unit=True,
            )
        elif variant is ArmVariant.RBFNN_PAPER:
            pcfg = paper or PaperNetworkConfig()
            adaptation = AdaptationGains(learning_rate=pcfg.learning_rate)
            centres = diagonal_centres(list(pcfg.centre_values), 15)
            self._nets.paper_joint = RBFNetwork(centres, pcfg.width, 3, adaptation)
            self._nets.paper_task = RBFNetwork(centres.copy(), pcfg.width, 3, adaptation)

    @property
    def network_weights(self) -> np.ndarray | None:
        """Current weights of the active network (for logs and Fig. 13-style plots)."""
        n = self._nets
        net = n.residual or n.paper_task
        return None if net is None else net.weights

    def step(self, dt: float, ref: ArmReference, meas: ArmMeasurement) -> ArmCommand:
        """Joint torques for one control period ``dt`` [s] (Eqs. 42-49; adapts Eq. 54)."""
        q, qd = meas.q, meas.qd
        task = ref.space is ArmSpace.TASK
        if task:
            pos, vel, jac, jac_dot = self.kinematics.task_state(q, qd)
            laws = self._task_laws
        else:
            pos, vel = q, qd
            laws = self._joint_laws

        rp, rv, ra = ref.position, ref.velocity, ref.acceleration
        e = (pos[0] - rp[0], pos[1] - rp[1], pos[2] - rp[2])
        ed = (vel[0] - rv[0], vel[1] - rv[1], vel[2] - rv[2])
        s0, v0, a0, k0 = laws[0].terms(e[0], ed[0], rv[0], ra[0])
        s1, v1, a1, k1 = laws[1].terms(e[1], ed[1], rv[1], ra[1])
        s2, v2, a2, k2 = laws[2].terms(e[2], ed[2], rv[2], ra[2])
        s = (s0, s1, s2)
        # v = eta_r_dot (or q_r_dot), a = eta_r_ddot, k = K(s)

        net_tau: Triple = (0.0, 0.0, 0.0)
        if self.variant is ArmVariant.RBFNN_PAPER:
            tau = self._paper_law(dt, task, e, ed, ref, s, (k0, k1, k2), jac if task else None)
        else:
            if self.gains.inertia_scaled_reaching:
                # K(s) in acceleration units, shaped by the inertia: J^T B_eta K = B J^-1 K,
                # i.e. K enters as a reference acceleration (module docstring)
                a0, a1, a2 = a0 - k0, a1 - k1, a2 - k2
                f0, f1, f2 = 0.0, 0.0, 0.0
            else:
                f0, f1, f2 = k0, k1, k2
            if task:
                jac_inv = inverse3(jac)
                qd_r = mat_vec(jac_inv, (v0, v1, v2))
                jd_qdr = mat_vec(jac_dot, qd_r)
                qdd_r = mat_vec(jac_inv, (a0 - jd_qdr[0], a1 - jd_qdr[1], a2 - jd_qdr[2]))
                force_term = mat_t_vec(jac, (meas.contact_force_n - f0, -f1, -f2))
                s_joint = mat_vec(jac_inv, s)
            else:
                qd_r, qdd_r = (v0, v1, v2), (a0, a1, a2)
                force_term = (-f0, -f1, -f2)
                s_joint = s
            model_tau = self.model.inverse_dynamics(q, qd, qd_r, qdd_r, meas.gravity_xz)
            t0 = model_tau[0] + force_term[0]
            t1 = model_tau[1] + force_term[1]
            t2 = model_tau[2] + force_term[2]
            if meas.free_base_inertia_kg_m2 is not None:
                d0, d1, d2 = self.model.free_base_inertial_correction(q, qdd_r, meas.free_base_inertia_kg_m2)
                t0, t1, t2 = t0 + d0, t1 + d1, t2 + d2
            net = self._nets.residual
            if net is not None:
                # in contact the impedance loop owns the force: learning there would fight it
                learn = abs(meas.contact_force_n) <= self._freeze_force_n
                if self._average_s > 0.0:
                    self._average_weights(net, dt, learn)
                n0, n1, n2 = net.output_and_adapt(q, s_joint, dt, learn)
                net_tau = (n0, n1, n2)
                t0, t1, t2 = t0 + n0, t1 + n1, t2 + n2
            tau = (t0, t1, t2)

        l0, l1, l2 = self.gains.torque_limit_nm
        t0, t1, t2 = tau
        c0 = -l0 if t0 < -l0 else (l0 if t0 > l0 else t0)
        c1 = -l1 if t1 < -l1 else (l1 if t1 > l1 else t1)
        c2 = -l2 if t2 < -l2 else (l2 if t2 > l2 else t2)
        saturated = c0 != t0 or c1 != t1 or c2 != t2
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
            raise FloatingPointError(f"arm controller produced a non-finite torque {(c0, c1, c2)}")
        return ArmCommand(
            torque_nm=(c0, c1, c2),
            sliding=s,
            error=e,
            network_torque_nm=net_tau,
            saturated=saturated,
        )

    def _average_weights(self, net: RBFNetwork, dt: float, learn: bool) -> None:
        """Track the weights' running mean while learning; on the tick learning stops, the
        network continues from that mean (a disturbance of a few Hz is averaged out)."""
        if learn:
            rows = net.weight_rows
            avg = self._w_average
            if avg is None:
                self._w_average = [list(row) for row in rows]
            else:
                # avg += c (w - avg), element by element (numpy's arithmetic, on floats)
                c = dt / (self._average_s + dt)
                for a, row in zip(avg, rows, strict=True):
                    for i, w in enumerate(row):
                        a[i] += c * (w - a[i])
        elif self._learning and self._w_average is not None:
            net.set_weights(self._w_average)
        self._learning = learn

    def _paper_law(
        self, dt: float, task: bool, e: Sequence[float], ed: Sequence[float], ref: ArmReference,
        s: Sequence[float], k_s: Sequence[float], jac: Mat | None,
    ) -> Triple:
        """``F = W^T h(X) - K(s)`` with ``X = (vartheta, vartheta_dot, eta_d, ...)`` (Eqs. 46, 49, 54)."""
        net = self._nets.paper_task if task else self._nets.paper_joint
        assert net is not None
        x = (-e[0], -e[1], -e[2], -ed[0], -ed[1], -ed[2], *ref.position, *ref.velocity, *ref.acceleration)
        out = net.output_and_adapt(x, s, dt)  # W_hat_dot = Gamma h r^T with r = -s
        force = (out[0] - k_s[0], out[1] - k_s[1], out[2] - k_s[2])
        if task:
            assert jac is not None
            return mat_t_vec(jac, force)
        return force
