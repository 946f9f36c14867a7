"""Quadrotor platform controller: NGFTSMC (+RBFNN) position, attitude and contact pitch.

Paper Eqs. 3-4 (model), 13-19 (altitude NGFTSMC), 23-32 (RBFNN), 10-12 (attitude
compensation for the contact force). Error ``e = actual - desired`` (Eq. 13).

Structure (Section 4.1, "decoupled by virtual control variables"):

1. x, y, z channels: ``a = x_dd_d - (alpha1 + beta1 p |e|^(p-1)) e_dot - K(s)`` (Eqs. 17-19),
   plus the contact feed-forward ``F_desired / m`` on x (the wall pushes the platform back
   along -x; Eq. 10). At hover this gives exactly ``theta_d = atan(F_desired / (m g))``
   (Eq. 12). While the tool presses on the wall (``PlatformReference.in_contact``) x can run
   on its own, gentler gains (``PlatformGains.contact_x``): the pitch is then scheduled by
   Eq. 12 and x only trims slow drift, which a mounted arm absorbs kinematically. The
   switch between the two x laws is bumpless (``PlatformGains.gain_handover_s``): both
   laws run and their outputs are blended, ``a = w a_new + (1 - w) a_old`` with ``w`` a
   quintic from 0 to 1 over the hand-over time (the classic bumpless transfer of gain
   scheduling, e.g. Astrom & Hagglund, *Advanced PID Control*, 2006, Sec. 3.5), and the
   new law's reference starts on the platform and returns to the setpoint along a quintic
   over the same time. At once, the free-flight gains on an error the contact gains let
   build up (the platform pushed back 25 mm by an unknown stiffer wall) stepped the pitch
   setpoint to its limit.
2. Virtual controls to thrust and desired attitude, inverting Eq. 3:
   ``theta_d = atan2(a_f, a_z + g)``, ``phi_d = atan2(-a_l, sqrt(a_f^2 + (a_z + g)^2))``
   with ``(a_f, a_l)`` the horizontal command in the yaw frame, and
   ``u1 = m (a_z + g) / (cos phi cos theta)`` (Eq. 19).
3. Attitude channels (``thrust_torque`` mode only): the same law with the Euler model of
   Eq. 4, ``u2 = I_xx a_phi - (I_yy - I_zz) theta_dot psi_dot`` (and Eq. 4's theta line
   read with ``phi_dot``, erratum 9; rotor gyroscopic term omitted: Omega is unknown).

A mounted arm's reaction on the body (base-motor torque plus the force it hangs on the
mount with) is given by :func:`arm_reaction_pitch_torque_nm`; the caller cancels it in the
rotor torques (:func:`add_torque_feedforward`) at the rate the joint torques change.

Variants: ``ngftsmc`` as above; ``rbfnn-paper`` replaces each channel's equivalent control
with ``W^T h(X)``, ``X = (e, e_dot, x_d, x_d_dot, x_d_ddot)`` and Table 1 layout
(Eqs. 26-28) and the law ``W_dot = -xi g s h`` (Eq. 32 read for W_hat, with
``g = cos phi cos theta / m`` for altitude, ``1`` for x/y, ``1 / I`` for attitude);
``rbfnn`` adds a residual acceleration learnt per channel on top of the nominal law.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.control.rbf_network import AdaptationGains, RBFBank, diagonal_centres
from companion.control.sliding_mode import AxisLaw, ReachingGains, SurfaceGains, sig_power_slope
from companion.control.trajectory import quintic_blend
from companion.control.variants import ControllerVariant

Triple = tuple[float, float, float]


class OutputMode(enum.Enum):
    """``attitude``: thrust + desired attitude for the autopilot; ``thrust_torque``: u1..u4."""

    ATTITUDE = "attitude"
    THRUST_TORQUE = "thrust_torque"


def contact_pitch_rad(force_n: float, mass_kg: float, gravity_m_s2: float) -> float:
    """Desired pitch that holds a contact force at hover, ``atan(F / (m g))`` (Eq. 12)."""
    return math.atan(force_n / (mass_kg * gravity_m_s2))


def contact_force_from_pitch(pitch_rad: float, mass_kg: float, gravity_m_s2: float) -> float:
    """Contact force balanced by a hovering pitch angle, ``m g tan(theta)`` (Eq. 11)."""
    return mass_kg * gravity_m_s2 * math.tan(pitch_rad)


def arm_reaction_pitch_torque_nm(
    joint1_torque_nm: float, contact_force_n: float, pitch_rad: float,
    mount_offset_xz_m: tuple[float, float], arm_mass_kg: float, gravity_m_s2: float,
) -> float:
    """Quasi-static pitch torque [N m, about body +y] a mounted arm exerts on the body.

    Two parts (Newton-Euler of the arm, its inertia neglected): the base motor's reaction
    ``+tau_1`` (a positive joint-1 torque turns link 1 about -y, so it turns the body about
    +y, nose down), and the force the arm hangs on the mount with. The arm is held by the
    mount against its weight and the wall's push ``F`` along -x (Eq. 37), so it loads the
    body with ``f = (-F, 0, -m_arm g)`` (world) at ``r = R_y(theta) (x_m, 0, z_m)``:
    ``M_y = r_z f_x - r_x f_z``. Cancelling this moment in the rotor torques removes the
    arm from the attitude loop (the paper treats it as a disturbance, Section 3).
    """
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    x_m, z_m = mount_offset_xz_m
    r_x = c * x_m + s * z_m
    r_z = -s * x_m + c * z_m
    return joint1_torque_nm - r_z * contact_force_n + r_x * arm_mass_kg * gravity_m_s2


def add_torque_feedforward(torque_nm: Triple, feedforward_nm: Triple, limit_nm: Triple) -> Triple:
    """``torque + feedforward`` clipped to the actuator limits [N m] (per axis)."""
    l0, l1, l2 = limit_nm
    return (
        max(-l0, min(l0, torque_nm[0] + feedforward_nm[0])),
        max(-l1, min(l1, torque_nm[1] + feedforward_nm[1])),
        max(-l2, min(l2, torque_nm[2] + feedforward_nm[2])),
    )


def axis_slopes(surface: SurfaceGains, reaching: ReachingGains) -> tuple[float, float]:
    """Small-error slopes of one translation channel [1/s]: the surface's
    ``lambda = alpha1 + beta1 d sig^(mu1/nu1)/de`` at 0 (Eq. 14) and the reaching law's
    ``kappa = alpha2 d sig^mu2/ds + D / phi`` at 0 (Eq. 18, boundary layer phi); near zero
    the law is ``a = -(lambda + kappa) e_dot - lambda kappa e``."""
    lam = surface.alpha1 + surface.beta1 * sig_power_slope(0.0, surface.power, surface.eps)
    kap = reaching.alpha2 * sig_power_slope(0.0, reaching.mu2, reaching.eps)
    kap += reaching.beta2 * sig_power_slope(0.0, reaching.nu2, reaching.eps)
    if reaching.boundary_layer > 0.0:
        kap += reaching.robust / reaching.boundary_layer
    return lam, kap


def attitude_lag_margin(lam: float, kap: float, attitude_tc_s: float) -> float:
    """Gain margin [-] of a translation loop ``a = -(lambda + kappa) e_dot - lambda kappa e``
    whose acceleration follows the command through the autopilot's attitude response,
    modelled as a first-order lag of time constant ``attitude_tc_s`` [s]: the closed loop
    ``tc s^3 + s^2 + (lambda + kappa) s + lambda kappa`` is stable iff (Routh)
    ``lambda + kappa > tc lambda kappa``; the margin is their ratio (> 1 stable; the loop
    limit-cycles at the tilt limit below 1, as 20 /s x/y gains did on ArduCopter's 0.15 s)."""
    if attitude_tc_s <= 0.0 or lam * kap <= 0.0:
        return math.inf
    return (lam + kap) / (attitude_tc_s * lam * kap)


@dataclass(frozen=True, slots=True)
class PlatformModelParams:
    """Nominal platform: mass [kg] of the whole aerial manipulator, inertia [kg m^2], g."""

    mass_kg: float = 2.32
    inertia_kg_m2: Triple = (0.032, 0.032, 0.048)
    gravity_m_s2: float = 9.8


@dataclass(frozen=True, slots=True)
class AxisGains:
    surface: SurfaceGains
    reaching: ReachingGains


@dataclass(frozen=True, slots=True)
class PlatformGains:
    """Gains per channel; tilt [rad], thrust [N] and torque [N m] limits."""

    x: AxisGains
    y: AxisGains
    z: AxisGains
    roll: AxisGains
    pitch: AxisGains
    yaw: AxisGains
    max_tilt_rad: float = 0.35
    thrust_range_n: tuple[float, float] = (0.0, 60.0)
    torque_limit_nm: Triple = (2.0, 2.0, 1.0)
    desired_rate_filter_s: float = 0.01
    max_horizontal_acc_m_s2: float = 4.0  # bound of the x/y virtual controls
    vertical_acc_range_m_s2: tuple[float, float] = (4.0, 6.0)  # largest descent / climb acceleration
    contact_x: AxisGains | None = None  # x gains while pressing on the wall (None: ``x``)
    gain_handover_s: float = 0.0  # x law switches blended over this [s] (0: at once)


@dataclass(frozen=True, slots=True)
class PlatformNetworkConfig:
    """Network of the RBFNN variants (Table 1: centres -2..2, width 5, xi = 0.4)."""

    centre_values: tuple[float, ...] = (-2.0, -1.0, 0.0, 1.0, 2.0)
    width: float = 5.0
    learning_rate: float = 0.4
    leakage: float = 0.0
    max_weight_norm: float = float("inf")
    dead_zone: float = 0.0
    input_scale: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    bias_unit: bool = False
    attitude_channels: bool = True  # networks on roll/pitch/yaw too (False: position channels only)


@dataclass(frozen=True, slots=True)
class PlatformReference:
    """Desired position/velocity/acceleration (world, z up), yaw, and contact force [N]."""

    position_m: Triple
    velocity_m_s: Triple = (0.0, 0.0, 0.0)
    acceleration_m_s2: Triple = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    contact_force_n: float = 0.0
    torque_feedforward_nm: Triple = (0.0, 0.0, 0.0)  # known body torque to cancel (thrust_torque)
    in_contact: bool = False  # the tool presses on the wall: x runs on ``PlatformGains.contact_x``


@dataclass(frozen=True, slots=True)
class PlatformState:
    """Measured position [m], velocity [m/s], Euler angles [rad] and their rates [rad/s]."""

    position_m: Triple
    velocity_m_s: Triple
    attitude_rad: Triple
    euler_rate_rad_s: Triple


@dataclass(frozen=True, slots=True)
class PlatformCommand:
    """Thrust u1 [N], torques u2..u4 [N m] (zero in attitude mode) and the desired attitude."""

    thrust_n: float
    torque_nm: Triple
    attitude_rad: Triple
    sliding: tuple[float, ...]


class PlatformController:
    """Position + attitude NGFTSMC (+RBFNN) of the quadrotor; ``step`` once per period."""

    def __init__(
        self,
        model: PlatformModelParams,
        gains: PlatformGains,
        variant: ControllerVariant = ControllerVariant.NGFTSMC,
        mode: OutputMode = OutputMode.THRUST_TORQUE,
        network: PlatformNetworkConfig | None = None,
    ) -> None:
        self.model = model
        # the residual network's share of the last attitude torques [N m] (rbfnn): what it
        # learnt to cancel, not something that accelerates the body (state predictors)
        self.last_network_torque_nm: Triple = (0.0, 0.0, 0.0)
        self.gains = gains
        self.variant = variant
        self.mode = mode
        self._pos_laws = _axis_laws((gains.x, gains.y, gains.z))
        self._att_laws = _axis_laws((gains.roll, gains.pitch, gains.yaw))
        contact_x = gains.contact_x
        self._contact_x_law = None if contact_x is None else AxisLaw(contact_x.surface, contact_x.reaching)
        # x law hand-over: the law in force and the one it replaces, the blend's progress
        # [0, 1], and each law's reference shift (x error at its start [m], progress [0, 1])
        self._x_law: AxisLaw = self._pos_laws[0]
        self._x_law_old: AxisLaw | None = None
        self._x_blend = 1.0
        self._x_shift = (0.0, 1.0)
        self._x_shift_old = (0.0, 1.0)
        self._pos_bank: RBFBank | None = None
        self._att_bank: RBFBank | None = None
        if variant is not ControllerVariant.NGFTSMC:
            cfg = network or PlatformNetworkConfig()
            adaptation = AdaptationGains(cfg.learning_rate, cfg.leakage, cfg.max_weight_norm, cfg.dead_zone)
            centres = diagonal_centres(list(cfg.centre_values), 5)
            scale = np.asarray(cfg.input_scale)
            self._pos_bank = RBFBank(3, centres, cfg.width, adaptation, scale, cfg.bias_unit)
            if cfg.attitude_channels or variant is ControllerVariant.RBFNN_PAPER:
                self._att_bank = RBFBank(3, centres, cfg.width, adaptation, scale, cfg.bias_unit)
        inertia = model.inertia_kg_m2
        self._att_input_gain = (1.0 / inertia[0], 1.0 / inertia[1], 1.0 / inertia[2])
        self._prev_att_d: Triple | None = None
        self._att_d_rate: list[float] = [0.0, 0.0, 0.0]

    @property
    def network_weights(self) -> np.ndarray | None:
        """Weights of the position and attitude networks stacked (6 x neurons), if any."""
        if self._pos_bank is None:
            return None
        if self._att_bank is None:
            return self._pos_bank.weights
        return np.vstack((self._pos_bank.weights, self._att_bank.weights))

    def step(self, dt: float, ref: PlatformReference, state: PlatformState) -> PlatformCommand:
        """One control period ``dt`` [s]: thrust, torques and desired attitude."""
        m = self.model.mass_kg
        g = self.model.gravity_m_s2
        paper = self.variant is ControllerVariant.RBFNN_PAPER
        phi, theta, psi = state.attitude_rad
        tilt = math.cos(phi) * math.cos(theta)

        # 1. position channels (Eqs. 14-19 per axis)
        p, v = state.position_m, state.velocity_m_s
        p_d, v_d, a_d = ref.position_m, ref.velocity_m_s, ref.acceleration_m_s2
        e0, e1, e2 = p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2]
        ed0, ed1, ed2 = v[0] - v_d[0], v[1] - v_d[1], v[2] - v_d[2]
        _, law_y, law_z = self._pos_laws
        law_x = self._select_x_law(dt, ref.in_contact, e0)
        sh, sh_rate, sh_acc = self._shift_value(self._x_shift)
        s0, _, acc_r0, k0 = law_x.terms(e0 - sh, ed0 - sh_rate, 0.0, a_d[0] + sh_acc)
        s1, _, acc_r1, k1 = law_y.terms(e1, ed1, 0.0, a_d[1])
        s2, _, acc_r2, k2 = law_z.terms(e2, ed2, 0.0, a_d[2])
        if paper:  # the network supplies the equivalent control below
            acc0, acc1, acc2 = -k0, -k1, -k2
        else:
            acc0, acc1, acc2 = acc_r0 - k0, acc_r1 - k1, acc_r2 - k2
        old = self._x_law_old
        if old is not None:  # bumpless hand-over: blend with the law being replaced
            w = quintic_blend(self._x_blend, 0.0, 1.0)[0]
            sh, sh_rate, sh_acc = self._shift_value(self._x_shift_old)
            so, _, acc_ro, ko = old.terms(e0 - sh, ed0 - sh_rate, 0.0, a_d[0] + sh_acc)
            acc_old = -ko if paper else acc_ro - ko
            acc0 = w * acc0 + (1.0 - w) * acc_old
            s0 = w * s0 + (1.0 - w) * so
        acc0 += ref.contact_force_n / m  # Eq. 10-12: hold the wall's reaction

        thrust_net = 0.0
        bank = self._pos_bank
        if bank is not None:
            x = (
                (e0, ed0, p_d[0], v_d[0], a_d[0]),
                (e1, ed1, p_d[1], v_d[1], a_d[1]),
                (e2, ed2, p_d[2], v_d[2], a_d[2]),
            )
            if paper:
                # x, y: equivalent acceleration; z: equivalent thrust u_eq [N] (Eq. 26-28),
                # learning through the altitude input gain cos(phi) cos(theta) / m (Eq. 32)
                out0, out1, thrust_net = bank.output_and_adapt(x, (s0, s1, (tilt / m) * s2), dt)
            else:
                out0, out1, out2 = bank.output_and_adapt(x, (s0, s1, s2), dt)
                acc2 += out2
            acc0 += out0
            acc1 += out1
        # the terminal terms are steep away from the surface: a few mm of error must not
        # become a free fall or a full-tilt dash, so the virtual controls are bounded
        lim_xy, (lim_down, lim_up) = self.gains.max_horizontal_acc_m_s2, self.gains.vertical_acc_range_m_s2
        acc0 = max(-lim_xy, min(lim_xy, acc0))
        acc1 = max(-lim_xy, min(lim_xy, acc1))
        if not paper:
            acc2 = max(-lim_down, min(lim_up, acc2))

        # 2. virtual controls -> desired roll/pitch and collective thrust (Eq. 3)
        cpsi, spsi = math.cos(psi), math.sin(psi)
        a_f = acc0 * cpsi + acc1 * spsi
        a_l = -acc0 * spsi + acc1 * cpsi
        if paper:
            thrust = thrust_net + m * acc2 / max(tilt, 0.2)
            vertical = max(thrust * tilt / m, 0.1 * g)
        else:
            vertical = max(acc2 + g, 0.1 * g)
            thrust = m * vertical / max(tilt, 0.2)
        lim = self.gains.max_tilt_rad
        theta_d = max(-lim, min(lim, math.atan2(a_f, vertical)))
        phi_d = max(-lim, min(lim, math.atan2(-a_l, math.hypot(a_f, vertical))))
        t_lo, t_hi = self.gains.thrust_range_n
        thrust = max(t_lo, min(t_hi, thrust))
        att_d = (phi_d, theta_d, ref.yaw_rad)

        if self.mode is OutputMode.ATTITUDE:
            return PlatformCommand(thrust, (0.0, 0.0, 0.0), att_d, (s0, s1, s2, 0.0, 0.0, 0.0))
        torque, s_att = self._attitude(dt, att_d, state, paper, ref.torque_feedforward_nm)
        return PlatformCommand(thrust, torque, att_d, (s0, s1, s2, *s_att))

    def _select_x_law(self, dt: float, in_contact: bool, x_error_m: float) -> AxisLaw:
        """The x law for this step (contact or free flight). When it changes, with
        ``gain_handover_s`` > 0, the law it replaces keeps running and the outputs are
        blended (see the module docstring), and the new law starts on a reference shifted
        onto the platform (:meth:`_shift_value`). A switch back during a hand-over swaps
        the two laws with their shifts (``w -> 1 - w``), so the output stays continuous."""
        target = self._contact_x_law if in_contact and self._contact_x_law is not None else self._pos_laws[0]
        handover = self.gains.gain_handover_s
        if target is not self._x_law:
            if handover > 0.0:
                if self._x_law_old is target:
                    self._x_blend = 1.0 - self._x_blend
                    self._x_shift, self._x_shift_old = self._x_shift_old, self._x_shift
                else:
                    self._x_blend = 0.0
                    self._x_shift_old = self._x_shift
                    self._x_shift = (x_error_m, 0.0)
                self._x_law_old = self._x_law
            self._x_law = target
            return target
        if handover > 0.0:
            step = dt / handover
            if self._x_law_old is not None:
                self._x_blend = min(1.0, self._x_blend + step)
                if self._x_blend >= 1.0:
                    self._x_law_old = None
            e0, p = self._x_shift
            if p < 1.0:
                self._x_shift = (e0, min(1.0, p + step))
            e0, p = self._x_shift_old
            if p < 1.0:
                self._x_shift_old = (e0, min(1.0, p + step))
        return target

    def _shift_value(self, shift: tuple[float, float]) -> tuple[float, float, float]:
        """A hand-over's reference shift [m], its rate [m/s] and acceleration [m/s^2]:
        ``e_0 (1 - b)`` with ``b`` the quintic over ``gain_handover_s`` (``e_0`` the x error
        when the law took over). The new law starts with no position error and brings the
        platform back to its setpoint along the quintic instead of by its own step response
        (the free-flight gains on 30 mm: 1.5 m/s^2, the tilt limit with the contact pitch)."""
        e0, p = shift
        if p >= 1.0 or e0 == 0.0:
            return 0.0, 0.0, 0.0
        duration = self.gains.gain_handover_s
        b, bd, bdd = quintic_blend(p * duration, 0.0, duration)
        return e0 * (1.0 - b), -e0 * bd, -e0 * bdd

    def _desired_attitude_rate(self, dt: float, att_d: Triple) -> list[float]:
        """Filtered finite difference of the desired attitude [rad/s]."""
        prev = self._prev_att_d
        self._prev_att_d = att_d
        if prev is None:
            return self._att_d_rate
        alpha = dt / (self.gains.desired_rate_filter_s + dt)
        rate = self._att_d_rate
        rate[0] += alpha * ((att_d[0] - prev[0]) / dt - rate[0])
        rate[1] += alpha * ((att_d[1] - prev[1]) / dt - rate[1])
        rate[2] += alpha * ((att_d[2] - prev[2]) / dt - rate[2])
        return rate

    def _attitude(
        self, dt: float, att_d: Triple, state: PlatformState, paper: bool, feedforward: Triple,
    ) -> tuple[Triple, Triple]:
        """Attitude NGFTSMC torques u2..u4 (Eq. 4 model, same law as Eq. 19)."""
        ixx, iyy, izz = self.model.inertia_kg_m2
        att = state.attitude_rad
        pd, td, yd = state.euler_rate_rad_s
        rd0, rd1, rd2 = self._desired_attitude_rate(dt, att_d)
        e0, e1, e2 = att[0] - att_d[0], att[1] - att_d[1], _wrap(att[2] - att_d[2])
        ed0, ed1, ed2 = pd - rd0, td - rd1, yd - rd2
        law_r, law_p, law_y = self._att_laws
        s0, _, acc_r0, k0 = law_r.terms(e0, ed0, 0.0, 0.0)
        s1, _, acc_r1, k1 = law_p.terms(e1, ed1, 0.0, 0.0)
        s2, _, acc_r2, k2 = law_y.terms(e2, ed2, 0.0, 0.0)
        if paper:
            u0, u1, u2 = ixx * -k0, iyy * -k1, izz * -k2
        else:
            u0 = ixx * (acc_r0 - k0) - (iyy - izz) * td * yd
            u1 = iyy * (acc_r1 - k1) - (izz - ixx) * pd * yd
            u2 = izz * (acc_r2 - k2) - (ixx - iyy) * pd * td
        bank = self._att_bank
        self.last_network_torque_nm = (0.0, 0.0, 0.0)
        if bank is not None:
            x = ((e0, ed0, att_d[0], rd0, 0.0), (e1, ed1, att_d[1], rd1, 0.0), (e2, ed2, att_d[2], rd2, 0.0))
            if paper:  # the network's output is a torque; it learns through 1 / I (Eq. 32)
                g0, g1, g2 = self._att_input_gain
                out0, out1, out2 = bank.output_and_adapt(x, (g0 * s0, g1 * s1, g2 * s2), dt)
                u0, u1, u2 = u0 + out0, u1 + out1, u2 + out2
            else:  # a residual angular acceleration
                out0, out1, out2 = bank.output_and_adapt(x, (s0, s1, s2), dt)
                net = (ixx * out0, iyy * out1, izz * out2)
                u0, u1, u2 = u0 + net[0], u1 + net[1], u2 + net[2]
                self.last_network_torque_nm = net
        limit = self.gains.torque_limit_nm
        return add_torque_feedforward((u0, u1, u2), feedforward, limit), (s0, s1, s2)


def _axis_laws(axes: tuple[AxisGains, AxisGains, AxisGains]) -> tuple[AxisLaw, AxisLaw, AxisLaw]:
    a, b, c = axes
    return (AxisLaw(a.surface, a.reaching), AxisLaw(b.surface, b.reaching), AxisLaw(c.surface, c.reaching))


def _wrap(angle: float) -> float:
    """Wrap an angle difference to (-pi, pi]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
