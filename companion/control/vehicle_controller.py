"""The two controllers on one vehicle: platform and arm, and how they share it.

The paper controls the platform and the arm as two subsystems and treats their coupling
as mutual disturbance (Section 3). On one airframe that is not enough at the 10 um level
a stiff wall asks for, so this module adds what the companion knows about the coupling:

* the arm works in a gravity-level frame at its base (Fig. 2): ``q1_level = q1 - pitch``;
  the wall distance is taken from the measured base position and the base velocity
  (with the mount lever's swing) is taken out of the tool reference;
* the platform holds the wall's reaction with the contact pitch of Eq. 12 (scheduled
  from the desired force, not fed back from the measured one: through the stiff wall that
  would close a positive loop), with gentler x gains while pressing;
* the arm's reaction on the body (base-motor torque and the load on the mount) is
  cancelled in the rotor torques (``thrust_torque`` mode): :meth:`VehicleController.rotor_torque`,
  to be called every ARM period with the platform law's torques (a platform period late
  the stale copy of the joint-1 torque acts as negative pitch damping);
* optional online wall (``wall_tracker``, :class:`~companion.control.wall_estimator.ContactWallTracker`):
  position and stiffness from the tool's world x and the force, so the impedance loop
  does not depend on knowing the wall (a 10x stiffer wall than assumed left 0.44 N of
  static error, whose push drove the platform 25 mm back and the arm to full stretch);
* optional fusion of the tool's velocity with the force sensor while pressing
  (:meth:`VehicleController.contact_velocity`): the force's rate below a crossover, the
  kinematics above, on a wall the touch showed to be about as stiff as assumed;
* optional latency compensation of the measured pose (:meth:`VehicleController.estimate`,
  a :class:`~companion.control.state_predictor.PosePredictor`): attitude and rates are
  integrated forward through their latency with the commanded body torques, position and
  velocity on the vehicle's centre of mass (arm offset from the encoders) through theirs.
  Both controllers then run on the estimate.

Pure: numbers in, commands out; the app and the study runner both call it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.arm_controller import ArmCommand, ArmController, ArmMeasurement, ArmReference, ArmSpace
from companion.control.impedance import ImpedanceOuterLoop
from companion.control.platform_controller import (
    OutputMode,
    PlatformCommand,
    PlatformController,
    PlatformReference,
    PlatformState,
    add_torque_feedforward,
    arm_reaction_pitch_torque_nm,
)
from companion.control.state_predictor import PosePredictor, arm_com_offset
from companion.control.wall_estimator import ContactWallTracker

Triple = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Pose:
    """Platform pose: position [m], velocity [m/s], Euler angles [rad] and rates [rad/s].

    ``translation_velocity_m_s``: the velocity [m/s] the platform's translation loops damp,
    when an estimate provides it (None: ``velocity_m_s``): the body's at low frequency, the
    vehicle centre of mass's at high frequency (state_predictor). The arm's base motion is
    the body's ``velocity_m_s``."""

    position_m: Triple
    velocity_m_s: Triple
    attitude_rad: Triple
    euler_rate_rad_s: Triple
    translation_velocity_m_s: Triple | None = None


@dataclass(frozen=True, slots=True)
class ContactTarget:
    """Press on the wall at world x ``wall_x_m`` with ``force_n`` (rate ``force_rate_n_s``).

    ``z_m`` and ``phi_rad`` hold the tool's height and angle in the level frame at the arm base.
    """

    wall_x_m: float
    z_m: float
    phi_rad: float
    force_n: float
    force_rate_n_s: float


def euler_rates_from_body_rates(attitude_rad: Triple, body_rate_rad_s: Triple) -> Triple:
    """Z-Y-X Euler angle rates [rad/s] from body rates (p, q, r) [rad/s]."""
    roll, pitch, _ = attitude_rad
    p, q, r = body_rate_rad_s
    sr, cr = math.sin(roll), math.cos(roll)
    cp = max(math.cos(pitch), 1e-6)
    tp = math.sin(pitch) / cp
    return p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp


class VehicleController:
    """Runs the platform and arm laws with the coupling terms above."""

    def __init__(
        self,
        platform: PlatformController,
        arm: ArmController,
        impedance: ImpedanceOuterLoop,
        mount_offset_m: Triple,
        arm_mass_kg: float,
        gravity_m_s2: float,
        max_torque_nm: Triple = (math.inf, math.inf, math.inf),
        predictor: PosePredictor | None = None,
        link_masses_kg: Triple | None = None,
        contact_wall_bandwidth_hz: float = 0.0,
        wall_stiffness_n_m: float = 10_000.0,
        contact_wall_min_force_n: float = 0.5,
        autopilot_attitude_wn_rad_s: Triple | None = None,
        autopilot_attitude_zeta: float = 0.85,
        joint_command_delay_ticks: int = 0,
        hold_in_body_frame: bool = False,
        wall_tracker: ContactWallTracker | None = None,
        contact_velocity_bandwidth_hz: float = 0.0,
    ) -> None:
        """``max_torque_nm``: rotor torque limits for :meth:`rotor_torque` [N m].
        ``predictor``: latency compensation for :meth:`estimate` (None: pass-through).
        ``link_masses_kg``: link masses [kg] for the arm's share of the vehicle CoM in the
        predictor (None: the arm model's nominal masses).
        ``contact_wall_bandwidth_hz`` [Hz] (0 = off): while the measured force exceeds
        ``contact_wall_min_force_n`` [N], the wall distance in the level frame is blended
        towards the one the tool itself measures, ``x_tool(q_level) - F / wall_stiffness_n_m``
        (encoders and force sensor), below this bandwidth: see :meth:`wall_distance`.
        ``autopilot_attitude_wn_rad_s`` [rad/s] / ``autopilot_attitude_zeta``: in
        ``attitude`` mode the torques are the autopilot's, not ours; the predictor then
        models its attitude loop as a per-axis second-order law (natural frequency, damping)
        plus the arm's reaction, which nothing cancels there (None: no angular acceleration
        modelled, the delayed rate is held).
        ``joint_command_delay_ticks`` (0 or 1): a joint torque command takes effect one arm
        period after it is sent (MIT servos answer a command with the state they had
        when it arrived: at 1 kHz the loop sees one period of delay). With 1,
        :meth:`predict_joints` integrates the measured joints one period ahead under the
        torque still acting, and :meth:`rotor_torque` cancels the reaction of that torque.
        ``hold_in_body_frame``: a joint-space hold (:meth:`arm_joint_step` with a constant
        reference) measures link 1 from the body axis instead of the true vertical.
        ``wall_tracker``: find the wall online in contact (:meth:`arm_contact_step`): its
        position and stiffness from the tool's WORLD x (the pose's arm base plus the
        kinematics) and the force, so the platform's motion is not read as the wall's;
        the stiffness estimate replaces ``wall_stiffness_n_m`` in the impedance target and
        in :meth:`wall_distance`. None: the wall of the :class:`ContactTarget` and ``k_t``.
        ``contact_velocity_bandwidth_hz`` [Hz] (0 = off): while the measured force exceeds
        ``contact_wall_min_force_n``, the tool's velocity along the wall normal is the
        force's below this crossover and the kinematics' above it, on a wall the touch
        showed to be about as stiff as ``wall_stiffness_n_m`` (:meth:`contact_velocity`)."""
        self.platform = platform
        self.arm = arm
        self.impedance = impedance
        self.mount = mount_offset_m
        self.arm_mass_kg = arm_mass_kg
        self.g = gravity_m_s2
        self.in_contact = False
        self.last_arm_torque: Triple = (0.0, 0.0, 0.0)
        self.last_force_n = 0.0
        self.last_tool: Triple = (math.nan, math.nan, math.nan)
        self.last_tool_ref: Triple = (math.nan, math.nan, math.nan)
        self.max_torque_nm = max_torque_nm
        self.predictor = predictor
        self.link_masses_kg = (
            link_masses_kg if link_masses_kg is not None else arm.model.params.link_masses_kg
        )
        self.pose_estimate: Pose | None = None
        self.contact_wall_bandwidth_hz = contact_wall_bandwidth_hz
        self.wall_stiffness_n_m = wall_stiffness_n_m
        self.contact_wall_min_force_n = contact_wall_min_force_n
        self._wall_correction_m = 0.0
        self.autopilot_attitude_wn_rad_s = autopilot_attitude_wn_rad_s
        self.autopilot_attitude_zeta = autopilot_attitude_zeta
        self._attitude_setpoint: Triple | None = None
        self.joint_command_delay_ticks = joint_command_delay_ticks
        self._acting_arm_torque: Triple = (0.0, 0.0, 0.0)
        self.hold_in_body_frame = hold_in_body_frame
        self.wall_tracker = wall_tracker
        self.contact_velocity_bandwidth_hz = contact_velocity_bandwidth_hz
        self._contact_p: float | None = None  # the complementary filter's penetration [m] (None: off)
        self._touch_speed: float | None = None  # the tool's speed towards the wall before the touch [m/s]
        self._touch_force: float | None = None  # the first force sample of the touch [N]
        self.touch_stiffness_n_m: float | None = None  # the wall's stiffness as the touch showed it

    def estimate(self, dt: float, pose: Pose, q: Triple, qd: Triple, thrust_n: float | None,
                 platform_torque_nm: Triple | None, contact_force_n: float = 0.0,
                 attitude_age_s: float = 0.0, position_age_s: float = 0.0) -> Pose:
        """Pose for both controllers from the measured (delayed) ``pose``: call once per arm
        period ``dt`` [s] with the encoders (q [rad], qd [rad/s]), the thrust [N] and the
        platform law's torques [N m] (without the arm-reaction feed-forward) applied
        during the period that just ended, the measured contact force [N], and how long ago
        the pose's attitude and position samples arrived [s] (0: this tick; a stream slower
        than the arm loop holds them). Without a predictor it returns ``pose`` unchanged.

        ``thrust_n`` None: the platform is not under this controller's command (the
        autopilot takes off, lands or holds on its own); the prediction then assumes an
        unaccelerated body instead of the last command, which may be seconds old."""
        if self.predictor is None:
            self.pose_estimate = pose
            return pose
        # the arm's share of the CoM offset from this tick's predicted attitude
        body_torque: Triple | None
        if thrust_n is None or platform_torque_nm is None:
            body_torque = None
        elif self.platform.mode is OutputMode.ATTITUDE:
            body_torque = self._autopilot_torque(pose)
        else:
            body_torque = self._nominal_torque(platform_torque_nm)
        att, rate = self.predictor.predict_attitude(dt, pose.attitude_rad, pose.euler_rate_rad_s, thrust_n,
                                                    body_torque, contact_force_n, attitude_age_s)
        pitch, pitch_rate = att[1], rate[1]
        off, off_rate = arm_com_offset(
            (q[0] - pitch, q[1], q[2]), (qd[0] - pitch_rate, qd[1], qd[2]), pitch, pitch_rate, self.mount,
            self.link_masses_kg, self.arm.kinematics.lengths3, self.platform.model.mass_kg,
        )
        e = self.predictor.update_position(pose.position_m, pose.velocity_m_s, off, off_rate, position_age_s)
        self.pose_estimate = Pose(e.position_m, e.velocity_m_s, e.attitude_rad, e.euler_rate_rad_s,
                                  e.translation_velocity_m_s)
        return self.pose_estimate

    def _autopilot_torque(self, pose: Pose) -> Triple:
        """Modelled body torques [N m] in ``attitude`` mode during the tick that ended: the
        autopilot's attitude loop, ``I (wn^2 (att_sp - att) - 2 zeta wn rate)`` per axis on
        the last estimate, plus the arm's reaction on pitch (not cancelled in this mode)."""
        wn = self.autopilot_attitude_wn_rad_s
        sp = self._attitude_setpoint
        last = self.predictor.last if self.predictor is not None else None
        # the joint torque that acted during the period that just ended
        acting = self._acting_arm_torque if self.joint_command_delay_ticks else self.last_arm_torque
        reaction = arm_reaction_pitch_torque_nm(
            acting[0], self.last_force_n, pose.attitude_rad[1], (self.mount[0], self.mount[2]),
            self.arm_mass_kg, self.g,
        )
        if wn is None or sp is None or last is None:
            return (0.0, reaction, 0.0)
        inertia = self.platform.model.inertia_kg_m2
        z = self.autopilot_attitude_zeta
        att, rate = last.attitude_rad, last.euler_rate_rad_s
        torque = [inertia[i] * wn[i] * (wn[i] * (sp[i] - att[i]) - 2.0 * z * rate[i]) for i in range(3)]
        return (torque[0], torque[1] + reaction, torque[2])

    def _nominal_torque(self, platform_torque_nm: Triple) -> Triple:
        """The platform law's torques without its residual network's part [N m]: the network
        cancels what it learnt (disturbance, model error), so the body's modelled
        acceleration is the nominal law's part."""
        net = self.platform.last_network_torque_nm
        return (platform_torque_nm[0] - net[0], platform_torque_nm[1] - net[1],
                platform_torque_nm[2] - net[2])

    def rotor_torque(self, platform_torque_nm: Triple, pose: Pose) -> Triple:
        """Rotor torques [N m]: the platform law's torques plus the cancellation of the arm's
        current reaction (last joint-1 torque and contact force), clipped to the limits.
        Call every arm period, right after :meth:`arm_joint_step` / :meth:`arm_contact_step`."""
        acting = self._acting_arm_torque if self.joint_command_delay_ticks else self.last_arm_torque
        reaction = arm_reaction_pitch_torque_nm(
            acting[0], self.last_force_n, pose.attitude_rad[1], (self.mount[0], self.mount[2]),
            self.arm_mass_kg, self.g,
        )
        return add_torque_feedforward(platform_torque_nm, (0.0, -reaction, 0.0), self.max_torque_nm)

    def predict_joints(self, dt: float, pose: Pose, q: Triple, qd: Triple, force_n: float,
                       free_base: bool = False) -> tuple[Triple, Triple]:
        """Joint angles [rad] and rates [rad/s] one arm period ``dt`` [s] ahead, when the
        servos apply a command one period late (``joint_command_delay_ticks``): the
        measured state integrated under the torque acting until the new command does,
        ``B(q) qdd = tau - H(q, qd) qd - V(q) - J_x^T F`` (the arm model of Eq. 31 in the
        level frame, the wall's force ``F`` [N] along -x at the tool). Without the delay:
        unchanged. ``free_base``: the body turns freely under joint 1's reaction (see
        :meth:`arm_joint_step`), which adds ``rhs_1 / I_pitch`` to joint 1's acceleration
        (``B_red^-1 = B^-1 + e_1 e_1^T / I_pitch``)."""
        if not self.joint_command_delay_ticks:
            return q, qd
        ql, qdl = self.level_joints(pose, q, qd)
        model = self.arm.model
        bias = model.inverse_dynamics(ql, qdl, qdl, (0.0, 0.0, 0.0))
        jx = self.arm.kinematics.jacobian(ql)[0]
        tau = self.last_arm_torque  # sent last period: it acts during the coming one
        rhs = [tau[i] - bias[i] - jx[i] * force_n for i in range(3)]
        qdd = model.solve_mass_matrix3(ql, rhs)
        if free_base:
            qdd = (qdd[0] + rhs[0] / self.platform.model.inertia_kg_m2[1], qdd[1], qdd[2])
        # integrated in the level frame (the links' motion there does not see the body's
        # rotation, only the motors' torques), returned relative to this pose's pitch
        h = 0.5 * dt * dt
        ql_next = [float(ql[i] + qdl[i] * dt + h * qdd[i]) for i in range(3)]
        qdl_next = [float(qdl[i] + dt * qdd[i]) for i in range(3)]
        pitch, pitch_rate = pose.attitude_rad[1], pose.euler_rate_rad_s[1]
        return ((ql_next[0] + pitch, ql_next[1], ql_next[2]),
                (qdl_next[0] + pitch_rate, qdl_next[1], qdl_next[2]))

    def base_x(self, pose: Pose) -> tuple[float, float]:
        """World x of the arm base [m] and its rate [m/s], lever swing included."""
        pitch, pitch_rate = pose.attitude_rad[1], pose.euler_rate_rad_s[1]
        c, s = math.cos(pitch), math.sin(pitch)
        xm, _, zm = self.mount
        x = pose.position_m[0] + c * xm + s * zm
        vx = pose.velocity_m_s[0] + (-s * xm + c * zm) * pitch_rate
        return x, vx

    def level_joints(self, pose: Pose, q: Triple, qd: Triple) -> tuple[Triple, Triple]:
        """Joint angles and rates with link 1 measured from the true vertical [rad, rad/s]."""
        return (q[0] - pose.attitude_rad[1], q[1], q[2]), (qd[0] - pose.euler_rate_rad_s[1], qd[1], qd[2])

    def holds_in_body_frame(self, ref_qd: Triple, ref_qdd: Triple) -> bool:
        """True when :meth:`arm_joint_step` with this reference rate [rad/s] and
        acceleration [rad/s^2] measures joint 1 from the body axis (``hold_in_body_frame``
        and a hold: both zero), not from the true vertical."""
        return self.hold_in_body_frame and not any(ref_qd) and not any(ref_qdd)

    def arm_joint_step(
        self,
        dt: float,
        pose: Pose,
        q: Triple,
        qd: Triple,
        force_n: float,
        ref_q: Triple,
        ref_qd: Triple,
        ref_qdd: Triple,
        free_base: bool = False,
    ) -> ArmCommand:
        """Joint-space move or hold of the level-frame joints (free space, Eqs. 42-49 with J = I).

        ``free_base``: nothing cancels joint 1's reaction on the body at the arm's rate (the
        autopilot flies on its own, or its attitude loop holds the body while joint 1 is
        held from the body axis: ``ArmLoop._attitude_body_hold``): the law uses the arm's
        inertia reduced by the body's pitch inertia; with the full one the sampled loop's
        gain on joint 1 is ~5x the design (body 0.032 kg m^2 against ~0.13 of the
        stretched arm) and the torques limit-cycle.

        With ``hold_in_body_frame``, a hold (``ref_qd = ref_qdd = 0``) is of the body-frame
        joints: the law then takes the thrust axis for the vertical. Why: the vehicle
        accelerates by tilting, ``a_x = g tan(theta)``, and keeping the links vertical in the
        world against that takes a joint-1 torque of about ``sum_i m_i l_ci g theta``
        (2.4 N m/rad for this arm) whose reaction tilts the body further. In
        ``thrust_torque`` mode the rotor torques cancel it (:meth:`rotor_torque`); in
        ``attitude`` mode only the autopilot's attitude loop resists it, and ArduCopter's
        stock stiffness is ATC_ANG_PIT_P x ATC_RAT_PIT_P x its torque authority = 4.5 x
        0.135 x 6 N m = 3.6 N m/rad: two thirds of it gone, the x loop limit-cycled at
        0.67 Hz. Along the thrust axis, the apparent vertical while tilting to accelerate,
        the hold needs no torque for it."""
        self.in_contact = False
        if self.holds_in_body_frame(ref_qd, ref_qdd):
            ql, qdl = q, qd
        else:
            ql, qdl = self.level_joints(pose, q, qd)
        ref = ArmReference(ArmSpace.JOINT, ref_q, ref_qd, ref_qdd)
        base = self.platform.model.inertia_kg_m2[1] if free_base else None
        cmd = self.arm.step(dt, ref, ArmMeasurement(ql, qdl, force_n, free_base_inertia_kg_m2=base))
        self._after_arm(cmd, force_n, ql, self.arm.kinematics.forward(ref_q))
        return cmd

    def arm_contact_step(
        self, dt: float, pose: Pose, q: Triple, qd: Triple, force_n: float, target: ContactTarget
    ) -> ArmCommand:
        """Impedance outer loop (Eqs. 33-40) and task-space inner loop (Eqs. 41-49)."""
        tracker = self.wall_tracker
        ql, qdl = self.level_joints(pose, q, qd)
        base_x, base_vx = self.base_x(pose)
        # in the world frame: the wall stays put while the platform moves
        tool_world = base_x + self.arm.kinematics.forward(ql)[0] if tracker is not None else math.nan
        if not self.in_contact:
            self.impedance.reset()
            self._touch_speed = self._touch_force = self.touch_stiffness_n_m = None
            self._contact_p = None
            if tracker is not None:
                # the search starts where the tool is, not at the assumed wall: the tool's
                # reference then starts at the tool (no step at the hand-over from the
                # approach; the platform's pitch alone moves the arm base ~0.1 mm/mrad)
                # and advances at the search speed until the wall is touched
                tracker.reset(tool_world)
            self.in_contact = True
        wall_x_m, stiffness = target.wall_x_m, None
        if tracker is not None:
            est = tracker.update(dt, force_n, target.force_n, target.force_rate_n_s, tool_world)
            wall_x_m, stiffness = est.wall_x_m, est.stiffness_n_m
        wall = self.wall_distance(dt, pose, ql, force_n, wall_x_m, stiffness)
        x_d, xd_d, xdd_d = self.impedance.step(wall, target.force_n, target.force_rate_n_s, force_n,
                                               stiffness)
        eta = (x_d, target.z_m, target.phi_rad)
        # the law's velocity error is J qd_level - (ref); shifting the reference by -dv makes
        # it the fused estimate's: (J qd_level + base_vx + dv) - xd_d
        dv = self.contact_velocity(dt, ql, qdl, base_vx, force_n, stiffness)
        ref = ArmReference(ArmSpace.TASK, eta, (xd_d - base_vx - dv, 0.0, 0.0), (xdd_d, 0.0, 0.0))
        cmd = self.arm.step(dt, ref, ArmMeasurement(ql, qdl, force_n))
        self._after_arm(cmd, force_n, ql, eta)
        return cmd

    def wall_distance(self, dt: float, pose: Pose, q_level: Triple, force_n: float, wall_x_m: float,
                      stiffness_n_m: float | None = None) -> float:
        """Wall x in the level frame at the arm base [m]: ``wall_x_m - base_x`` from the pose,
        plus a correction low-passed (first order, ``contact_wall_bandwidth_hz``) towards the
        contact's own measurement ``x_tool - F / k`` while pressing (``k``: ``stiffness_n_m``,
        the online estimate, else ``k_t``). Below the bandwidth
        the distance is the tool's (errors of the pose estimate and a slowly wandering
        attitude are common to the tool and the reference and drop out); above it, the
        pose's (the body's fast motion). The correction is frozen out of contact."""
        base_x, _ = self.base_x(pose)
        from_pose = wall_x_m - base_x
        if self.contact_wall_bandwidth_hz <= 0.0:
            return from_pose
        if force_n > self.contact_wall_min_force_n:
            k_wall = stiffness_n_m or self.wall_stiffness_n_m
            from_contact = self.arm.kinematics.forward(q_level)[0] - force_n / k_wall
            a = 1.0 - math.exp(-2.0 * math.pi * self.contact_wall_bandwidth_hz * dt)
            self._wall_correction_m += a * (from_contact - from_pose - self._wall_correction_m)
        return from_pose + self._wall_correction_m

    #: the touch check of :meth:`contact_velocity`: a force sample above this starts it [N]
    #: (ten times the force sensor's noise)
    TOUCH_FORCE_N = 0.1
    #: the fusion is used only on a wall the touch shows within these factors of the
    #: stiffness it assumes (the touch reads ~0.8x: the tool slows as the force builds;
    #: measured on seed 1: 0.77x on the assumed wall, 0.67x / 0.82x / 0.80x on walls 0.5x /
    #: 2x / 10x as stiff; with the fusion the 2x wall's hold error was 0.18 N against 0.06 N).
    #: One tick of force is a noisy reading: on the assumed wall seeds 2 and 6 read 0.95x and
    #: 1.45x (seed 6 met the wall at 9.5 mm/s, not 11.9), so seed 6 flies without the fusion.
    TOUCH_STIFFNESS_RATIO = (0.5, 1.25)
    #: and only after a touch at least this fast [m/s] (the guarded move's 10 mm/s)
    TOUCH_MIN_SPEED_M_S = 0.002

    def contact_velocity(self, dt: float, q_level: Triple, qd_level: Triple, base_vx_m_s: float,
                         force_n: float, stiffness_n_m: float | None = None) -> float:
        """Correction [m/s] to the tool's world x velocity while pressing: a first-order
        complementary filter (Higgins, IEEE Trans. AES 11(3), 1975) of the kinematic velocity
        ``v_kin = base_vx + J_x(q_level) qd_level`` (encoders, the pose's velocity and the
        gyro's pitch rate: ~1 mm/s of noise per sample from 3 mrad/s of gyro noise on the
        ~0.4 m from the body to the tool, more from the pose's velocity) and of the
        penetration the force sensor measures, ``y = F / k`` (0.01 N of noise is 1 um at
        10 kN/m; the wall is at rest)::

            p^- = p + T v_kin,    p = p^- + a (y - p^-),    a = 1 - exp(-2 pi f_c T)
            v = (p - p_prev) / T = v_kin + a (y - p^-) / T

        i.e. ``v = s/(s + w_c) v_kin + w_c/(s + w_c) dy/dt``: the force's rate below the
        crossover ``f_c = contact_velocity_bandwidth_hz``, the kinematics above. Returns
        ``v - v_kin``. Why: the task-space law turns a velocity error ``n`` into a tool
        position error ``n (lambda + kappa) / (s^2 + (lambda + kappa) s + lambda kappa)``
        (Eq. 42 with ``s_dot = -K_a(s)``; 0.01 s at DC with 200 /s each), so the kinematic
        velocity's noise below ~30 Hz reached the wall as ~100 N per m/s: most of the app's
        hold error. ``k``: ``stiffness_n_m`` (the online estimate), else ``k_t``.

        ``dy/dt`` is the tool's velocity only if ``k`` is the wall's: on a wall ``r`` times
        stiffer it reads ``r`` times the velocity, and the loop's damping below ``f_c``,
        ``r`` times its design and lagged by the force's latency, broke the contact on a
        10x wall. So the touch checks the wall first: the tool meets it at the guarded
        move's speed ``v0`` (the kinematic velocity low-passed before the touch), and the
        force's step over the tick after its first sample above ``TOUCH_FORCE_N`` gives
        ``k_touch = (F_2 - F_1) / (T v0)``. Only within ``TOUCH_STIFFNESS_RATIO`` times ``k``
        (and after a touch faster than ``TOUCH_MIN_SPEED_M_S``) is the filter used, from
        ``contact_wall_min_force_n`` [N] of force on; otherwise (and with ``f_c`` 0): 0."""
        f_c = self.contact_velocity_bandwidth_hz
        if f_c <= 0.0:
            return 0.0
        k_wall = stiffness_n_m or self.wall_stiffness_n_m
        low, high = self.TOUCH_STIFFNESS_RATIO
        k_touch = self.touch_stiffness_n_m
        if k_touch is not None and not k_wall * low <= k_touch <= k_wall * high:
            return 0.0  # the touch showed another wall: no fusion for this contact
        jx = self.arm.kinematics.jacobian(q_level)[0]
        v_kin = base_vx_m_s + jx[0] * qd_level[0] + jx[1] * qd_level[1] + jx[2] * qd_level[2]
        if self.touch_stiffness_n_m is None:
            if self._touch_force is None:
                if force_n < self.TOUCH_FORCE_N:
                    b = 1.0 - math.exp(-2.0 * math.pi * 30.0 * dt)  # ~5 ms of averaging
                    v0 = self._touch_speed
                    self._touch_speed = v_kin if v0 is None else v0 + b * (v_kin - v0)
                    return 0.0
                self._touch_force = force_n
                return 0.0
            v0 = self._touch_speed if self._touch_speed is not None else 0.0
            k_touch = (force_n - self._touch_force) / (dt * v0) if v0 >= self.TOUCH_MIN_SPEED_M_S else 0.0
            self.touch_stiffness_n_m = k_touch
        if (force_n <= self.contact_wall_min_force_n
                or not k_wall * low <= self.touch_stiffness_n_m <= k_wall * high):
            self._contact_p = None
            return 0.0
        y = force_n / k_wall
        if self._contact_p is None:  # from the first sample on: no correction at the start
            self._contact_p = y - dt * v_kin
        p_pred = self._contact_p + dt * v_kin
        a = 1.0 - math.exp(-2.0 * math.pi * f_c * dt)
        self._contact_p = p_pred + a * (y - p_pred)
        return a * (y - p_pred) / dt

    def _after_arm(self, cmd: ArmCommand, force_n: float, q_level: Triple, ref_tool: Triple) -> None:
        self._acting_arm_torque = self.last_arm_torque  # still acting for one more period (delay 1)
        self.last_arm_torque = cmd.torque_nm
        self.last_force_n = force_n
        self.last_tool = self.arm.kinematics.forward(q_level)
        self.last_tool_ref = ref_tool

    def platform_step(self, dt: float, pose: Pose, ref: PlatformReference,
                      reaction_feedforward: bool = True) -> PlatformCommand:
        """Platform law (Eqs. 13-19, 28) with the arm's reaction cancelled (thrust_torque mode).

        ``reaction_feedforward=False``: the law's torques alone; the caller then adds the
        cancellation every arm period with :meth:`rotor_torque` (what the study does)."""
        # without the body's fast swing about the vehicle CoM (state_predictor docstring)
        tv = pose.translation_velocity_m_s
        velocity = tv if tv is not None else pose.velocity_m_s
        state = PlatformState(pose.position_m, velocity, pose.attitude_rad, pose.euler_rate_rad_s)
        if reaction_feedforward and self.platform.mode is OutputMode.THRUST_TORQUE:
            reaction = arm_reaction_pitch_torque_nm(
                self.last_arm_torque[0],
                self.last_force_n,
                pose.attitude_rad[1],
                (self.mount[0], self.mount[2]),
                self.arm_mass_kg,
                self.g,
            )
            ref = PlatformReference(
                ref.position_m,
                ref.velocity_m_s,
                ref.acceleration_m_s2,
                ref.yaw_rad,
                ref.contact_force_n,
                (0.0, -reaction, 0.0),
                ref.in_contact,
            )
        cmd = self.platform.step(dt, ref, state)
        self._attitude_setpoint = cmd.attitude_rad
        return cmd
