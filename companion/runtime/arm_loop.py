"""The arm loop: joints + force sensor -> impedance and task-space NGFTSMC (or a joint move) -> torques.

One :meth:`ArmLoop.tick` per arm period (``arm.rate_hz``, 1 kHz), one way through:

1. **read** the devices once (:class:`ArmInputs`: vehicle state, autopilot status, joints,
   force, servo reply ages);
2. **estimate** the pose (latency-compensated) and the joints one period ahead, across the
   servos' command delay (``VehicleController``);
3. **decide**: the safety supervisor judges this tick's health and returns reactions,
   which this loop applies (:meth:`ArmLoop._apply`); the contact's own logic
   (:class:`~companion.mission.contact.ContactTracker`: touch, wall estimate, penetration)
   gives the contact target; the arm law gives the torque, and the
   :class:`~companion.safety.torque_guard.TorqueGuard` what of it may go out;
4. **act**: the joint torques (and in thrust_torque mode the rotors) written once;
5. **record** the arm channel and the hold-phase force statistics.

A fault reaction starts here, in the loop (force to zero, the tool off the wall, a failed
joint switched off, platform commands stopped); the mission's safe sequence finishes it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.control.platform_controller import OutputMode
from companion.control.state_predictor import SampleAge
from companion.control.trajectory import QuinticSegment, ViaSegment
from companion.control.vehicle_controller import Pose, VehicleController
from companion.drivers.base import (
    Autopilot,
    AutopilotStatus,
    ForceSample,
    ForceSensor,
    JointActuators,
    JointSample,
    JointTorqueCommand,
    VehicleState,
)
from companion.flightlog.recorder import Channel
from companion.mission.contact import ContactTracker
from companion.mission.runner import ArmMode, MissionRunner
from companion.profiles.app_profile import SafetyCfg
from companion.runtime.platform_loop import LoopExchange, LoopWatchdog, RotorOutput, measured_pose
from companion.runtime.scheduler import LoopStats
from companion.safety.supervisor import HealthSample, Reaction, SafetySupervisor
from companion.safety.torque_guard import TorqueGuard

#: Mission phases in which the vehicle stands on the ground (armed at most, rotors idle)
GROUND_PHASES = frozenset({"idle", "preflight", "arm"})

Triple = tuple[float, float, float]
#: a joint path sampled at one time: position [rad], rate [rad/s], acceleration [rad/s^2]
JointReference = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]


@dataclass
class ForceStats:
    """Hold-phase force error (measured, and true in simulation) and peaks [N]."""

    n: int = 0
    sum_sq: float = 0.0
    sum_sq_true: float = 0.0
    peak: float = 0.0
    peak_true: float = 0.0

    def rms(self, true: bool = False) -> float | None:
        if self.n == 0:
            return None
        return math.sqrt((self.sum_sq_true if true else self.sum_sq) / self.n)

    def add(self, error_n: float, true_error_n: float | None) -> None:
        self.n += 1
        self.sum_sq += error_n * error_n
        self.peak = max(self.peak, abs(error_n))
        if true_error_n is not None:
            self.sum_sq_true += true_error_n * true_error_n
            self.peak_true = max(self.peak_true, abs(true_error_n))


@dataclass(frozen=True, slots=True)
class ArmInputs:
    """Everything one arm tick reads from the devices, read once at its start."""

    vehicle: VehicleState | None
    status: AutopilotStatus
    joints: JointSample | None
    force: ForceSample | None
    joint_reply_age_s: tuple[float, ...]
    joint_implausible: int  # servo replies the driver did not believe, so far
    force_implausible: int  # force readings the driver did not believe, so far
    # a MAVLink autopilot's trust counters and its record of the companion's last request
    # (None for a backend without them: the supervisor's rules that need them stay off)
    telemetry_implausible: int | None = None
    telemetry_implausible_run: int | None = None
    commanded: Any = None  # CommandedState: armed, modes_ok, seq


@dataclass
class ArmDevices:
    """The devices the arm loop reads and writes."""

    autopilot: Autopilot
    joints: JointActuators
    force_sensor: ForceSensor

    def __post_init__(self) -> None:
        # a MAVLink driver's extras (link_status, last_commanded), looked up once
        self._link_status: Callable[[], Any] | None = getattr(self.autopilot, "link_status", None)
        self._last_commanded: Callable[[], Any] | None = getattr(self.autopilot, "last_commanded", None)

    def read(self) -> ArmInputs:
        j = self.joints
        link = self._link_status() if self._link_status is not None else None
        return ArmInputs(
            self.autopilot.latest_state(),
            self.autopilot.status(),
            j.latest(),
            self.force_sensor.latest(),
            tuple(j.reply_age_s(i) for i in range(j.joint_count)),
            j.implausible_total(),
            self.force_sensor.implausible_total(),
            None if link is None else link.implausible,
            None if link is None else link.implausible_run,
            self._last_commanded() if self._last_commanded is not None else None,
        )


class ArmLoop:
    """One arm tick: read, estimate, decide (safety, contact, law), act, record."""

    def __init__(
        self,
        devices: ArmDevices,
        control: VehicleController,
        runner: MissionRunner,
        contact: ContactTracker,
        supervisor: SafetySupervisor,
        safety: SafetyCfg,
        stow_joints_rad: Triple,
        rate_hz: float,
        exchange: LoopExchange,
        rotors: RotorOutput,
        channel: Channel,
        event: Callable[[str, str], None],
        watchdog: LoopWatchdog,
        true_force_n: Callable[[], float] | None = None,
        controller_nan: Callable[[], bool] | None = None,
        joint_limits_rad: tuple[Triple, Triple] | None = None,
    ) -> None:
        self.devices = devices
        self.control = control
        self.runner = runner
        self.contact = contact
        self.supervisor = supervisor
        self.safety = safety
        self.stow = stow_joints_rad
        self.period_s = 1.0 / rate_hz
        self.exchange = exchange
        self.rotors = rotors
        self.channel = channel
        self.event = event
        self.watchdog = watchdog
        self.true_force_n = true_force_n  # the simulated world's contact force [N], for the statistics
        self.controller_nan = controller_nan  # fault injection: the law's output replaced by NaN
        self.joint_limits_rad = joint_limits_rad  # (min, max) [rad], for the quick retract's via posture
        self.torque_guard = TorqueGuard(supervisor, safety.controller_fault_hold_s)
        self.stats: LoopStats | None = None  # this loop's timing, for the overrun rule
        self.force_stats = ForceStats()
        self.force_peak_n = 0.0
        self._force_valid = True  # False once the supervisor found the force reading unusable
        self._last_t = math.nan  # the last tick [s]
        # the autopilot streams attitude and position slower than the arm loop runs
        self._attitude_age = SampleAge()
        self._position_age = SampleAge()
        self._quick_retract_at = math.inf  # when a quick retract starts [s]
        self._quick_retracting = False  # a quick retract's path is the arm's setpoint
        self._overruns_seen = 0
        self._missed_in_a_row = 0  # arm periods missed by consecutive overrunning ticks
        self._frozen_joints: dict[int, float] = {}  # failed joint -> its last reading [rad]

    # ------------------------------------------------------------------ the tick
    def tick(self, t: float) -> None:
        self.watchdog.ticked.add("arm")
        inputs = self.devices.read()
        vs, js, fs = inputs.vehicle, inputs.joints, inputs.force
        measured = measured_pose(vs)
        if measured is None or js is None:
            return
        assert vs is not None  # measured is its pose
        for reaction in self.supervisor.check(self._health(t, inputs, js)):
            self._apply(t, reaction, js)
        if t >= self._quick_retract_at:
            self._quick_retract(t)
        force = fs.force_n[0] if fs is not None and self._force_valid else 0.0
        q = (js.position_rad[0], js.position_rad[1], js.position_rad[2])
        qd = (js.velocity_rad_s[0], js.velocity_rad_s[1], js.velocity_rad_s[2])
        q_live, qd_live = q, qd
        for i, held in self._frozen_joints.items():  # a failed joint: its last reading, at rest
            q = (held, q[1], q[2]) if i == 0 else (q[0], held, q[2]) if i == 1 else (q[0], q[1], held)
            qd = (0.0, qd[1], qd[2]) if i == 0 else (qd[0], 0.0, qd[2]) if i == 1 else (qd[0], qd[1], 0.0)
        vc = self.control
        sp = self.runner.setpoints
        # one pose per arm period, latency-compensated when `estimation.enabled`
        last = self.exchange.platform_cmd
        # the autopilot flies on its own (takeoff, landing, its hold): its command is unknown,
        # and the platform loop's last one may be seconds old (it made the landing's torques
        # chatter at their limits)
        thrust: float | None = None
        torque: Triple | None = None
        if last is not None and sp.platform_active:
            thrust, torque = last.thrust_n, last.torque_nm
        pushing = force if sp.arm_mode is ArmMode.CONTACT else 0.0
        period = self.period_s
        # the time since the last tick [s]: longer than a period after missed ticks
        dt = period if math.isnan(self._last_t) else min(max(t - self._last_t, period), 10.0 * period)
        self._last_t = t
        attitude_age = self._attitude_age.update(vs.attitude_seq if vs.attitude_seq >= 0 else vs.seq, dt)
        position_age = self._position_age.update(vs.position_seq if vs.position_seq >= 0 else vs.seq, dt)
        pose = vc.estimate(dt, measured, q_live, qd_live, thrust, torque, pushing, attitude_age, position_age)
        self.exchange.pose = pose
        # Without our platform command the arm's reaction on the body is not cancelled:
        # holding link 1 level against the body's pitch then closes a loop through the
        # autopilot's attitude control (a ~25 Hz body-arm oscillation, joint torques at
        # their limits through the landing). The arm holds its posture on the body instead.
        # Before take-off (and disarmed) the ground holds the body: it takes joint 1's
        # reaction (not a free base), and the arm holds its posture on the body. The pose
        # estimate models a free body: its predicted pitch swung with each joint-1 torque,
        # and the arm, holding link 1 level against it, buzzed at 250 Hz on the ground. From
        # the take-off the body is free at once (it lifts in the phase's first 0.1 s).
        on_ground = sp.phase in GROUND_PHASES or not inputs.status.armed
        # the joint move's reference at t, sampled once for the free-base rule and the law
        ref = sp.arm_path.sample(t) if sp.arm_mode is ArmMode.JOINT and sp.arm_path is not None else None
        free_base = not on_ground and (not sp.platform_active or self._attitude_body_hold(ref))
        arm_pose = _on_the_body(pose) if on_ground or not sp.platform_active else pose
        q, qd = vc.predict_joints(period, arm_pose, q, qd, force, free_base)  # across the servos' delay
        q_level, _ = vc.level_joints(arm_pose, q, qd)
        obs = self.runner.obs
        obs.position_m = pose.position_m
        obs.q_level = q_level
        obs.arm_base_x_m = vc.base_x(pose)[0]
        obs.force_n = force
        self.force_peak_n = max(self.force_peak_n, force)
        if sp.arm_mode is ArmMode.OFF:
            obs.tool_level = vc.arm.kinematics.forward(q_level)
            return
        if sp.arm_mode is ArmMode.JOINT and sp.arm_path is None:  # hold where it is until told
            sp.arm_path = QuinticSegment(t, 0.0, q_level, q_level)
            ref = sp.arm_path.sample(t)
        joint_torque: Triple = (math.nan, math.nan, math.nan)
        error = ""
        try:
            joint_torque = self._arm_law(t, dt, arm_pose, q, qd, q_level, force, free_base, ref)
        except (ArithmeticError, ValueError) as err:  # a non-finite torque, a singular Jacobian
            error = f"{type(err).__name__}: {err}"
        if self.controller_nan is not None and self.controller_nan():
            joint_torque = (math.nan, math.nan, math.nan)
        all_off = len(sp.torque_off_joints) >= 3
        joint_torque, reactions = self.torque_guard.check(t, joint_torque, error, all_off)
        for reaction in reactions:
            self._apply(t, reaction, js)
        off = sp.torque_off_joints
        if off:
            joint_torque = (
                0.0 if 0 in off else joint_torque[0],
                0.0 if 1 in off else joint_torque[1],
                0.0 if 2 in off else joint_torque[2],
            )
        self.devices.joints.send_torques(JointTorqueCommand(t, joint_torque))
        self.rotors.send(t, pose)
        force_sp = sp.desired_force(t)[0]
        self.channel.append(
            t,
            *q,
            *joint_torque,
            vc.last_tool[0],
            vc.last_tool[1],
            vc.last_tool_ref[0],
            vc.last_tool_ref[1],
            force,
            force_sp,
        )

    def _attitude_body_hold(self, ref: JointReference | None) -> bool:
        """A joint hold measured from the body axis (``arm.hold_frame: body``) while the
        autopilot's attitude loop flies the body (``attitude`` output mode).

        Joint 1 measured from the body sees the reduced inertia ``B_00 I_b / (B_00 + I_b)``
        wherever nothing holds the body's pitch at the arm's rate: the body turns back under
        each joint-1 torque. Our rotor torques cancel that reaction only in
        ``thrust_torque`` mode; the autopilot's attitude loop (PX4 MC_PITCH_P 4, ArduCopter
        ATC_ANG_PIT_P 4.5: a few rad/s) does not. With the full arm inertia the law's
        sampled gain on joint 1 was 5.2x its design (stowed: B_00 0.134 kg m^2, body
        I_b 0.032, reduced 0.026), ``(lambda + kappa) T`` 2.07 against the bound 2 (below
        it with the servos' period of delay): joint 1 buzzed at ~190 Hz at its 18 N m
        limit from the take-off to the landing (PX4 and ArduCopter models). A hold measured
        from the true vertical (``hold_frame: level``, as in the approach's moves) sees
        the full inertia and stays as it is. ``ref``: the joint move's reference now (None:
        no path yet, the arm is held where it is)."""
        vc = self.control
        if self.runner.setpoints.arm_mode is not ArmMode.JOINT or vc.platform.mode is not OutputMode.ATTITUDE:
            return False
        if ref is None:
            return vc.hold_in_body_frame
        _, v, a = ref
        return vc.holds_in_body_frame((v[0], v[1], v[2]), (a[0], a[1], a[2]))

    def _arm_law(self, t: float, dt: float, pose: Pose, q: Triple, qd: Triple, q_level: Triple,
                 force: float, free_base: bool, ref: JointReference | None) -> Triple:
        """Joint torques [N m] of the arm law for the current setpoints (joint move to
        ``ref``, the path's position, rate and acceleration at ``t``; or contact)."""
        vc = self.control
        sp = self.runner.setpoints
        obs = self.runner.obs
        if sp.arm_mode is ArmMode.JOINT and ref is not None:
            p, v, a = ref
            cmd = vc.arm_joint_step(
                dt, pose, q, qd, force, (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]),
                free_base,
            )
            obs.tool_level = vc.last_tool  # forward kinematics of q_level, done by the step
            return cmd.torque_nm
        if not vc.in_contact:
            self.contact.reset()
        target = self.contact.target(t, dt, force, obs.arm_base_x_m, q_level)
        cmd = vc.arm_contact_step(dt, pose, q, qd, force, target)
        obs.tool_level = vc.last_tool
        penetration = self.contact.penetration_m(obs.arm_base_x_m + obs.tool_level[0])
        c = sp.contact
        if not c.releasing:  # releasing: the limits no longer apply
            max_force, max_pen = self.runner.contact_limits
            reaction = self.supervisor.check_contact(t, force, max_force, penetration, max_pen)
            if reaction is not None:
                self._apply(t, reaction, None)
        if c.in_hold_segment:
            true_force = self.true_force_n
            self.force_stats.add(force - target.force_n,
                                 None if true_force is None else true_force() - target.force_n)
        return cmd.torque_nm

    # ------------------------------------------------------------------ safety
    def _health(self, t: float, inputs: ArmInputs, js: JointSample) -> HealthSample:
        """This tick's inputs of the safety supervisor."""
        status, vs, fs = inputs.status, inputs.vehicle, inputs.force
        stats = self.stats
        if stats is not None:
            missed = stats.overruns - self._overruns_seen  # by the previous tick
            self._overruns_seen = stats.overruns
            self._missed_in_a_row = self._missed_in_a_row + missed if missed else 0
        sp = self.runner.setpoints
        return HealthSample(
            t_s=t,
            link_ok=status.link_ok,
            telemetry_seq=None if vs is None else vs.seq,
            armed=status.armed,
            mode=status.mode,
            commanding_platform=sp.platform_active,
            battery_v=status.battery_v,
            position_m=None if vs is None else vs.position_m,
            force_seq=None if fs is None else fs.seq,
            force_n=math.nan if fs is None else fs.force_n[0],
            arm_active=sp.arm_mode is not ArmMode.OFF,
            pressing=sp.arm_mode is ArmMode.CONTACT and not sp.contact.releasing,
            joint_reply_age_s=inputs.joint_reply_age_s,
            joint_error_code=js.error_code,
            joint_temperature_c=js.temperature_c,
            arm_missed_periods=self._missed_in_a_row,
            autopilot_decision=status.autopilot_decision,
            joint_implausible=inputs.joint_implausible,
            force_implausible=inputs.force_implausible,
            telemetry_implausible=inputs.telemetry_implausible,
            telemetry_implausible_run=inputs.telemetry_implausible_run,
            commanded_armed=None if inputs.commanded is None else inputs.commanded.armed,
            commanded_modes=None if inputs.commanded is None else inputs.commanded.modes_ok,
            commanded_seq=None if inputs.commanded is None else inputs.commanded.seq,
        )

    def _apply(self, t: float, reaction: Reaction, js: JointSample | None) -> None:
        """Start a fault reaction from the loop; the mission's safe sequence finishes it.

        Pressing: the commanded force to zero over safety.force_ramp_s and the tool pulled
        safety.backoff_m off the wall (in task space, so the body's motion is taken out).
        When the platform is no longer the companion's, or the pose is stale
        (``Reaction.retract_at_once``), the arm folds away right after the ramp instead
        (:meth:`_quick_retract`), from a later reaction too.
        Moving in joint space outside the safe sequence: stop where it is. A failed joint's
        reading is no longer used: the law holds its last value, so the other joints do not
        chase the joint as it goes limp (it sheds the force under gravity).
        """
        sp = self.runner.setpoints
        cfg = self.safety
        self.event("fault", f"{reaction.fault.value}: {reaction.reason}")
        self.event("reaction", f"{reaction.fault.value}: {reaction.describe()}")
        if reaction.all_joints_off:
            sp.torque_off_joints.update(range(3))
        if reaction.joint is not None:
            sp.torque_off_joints.add(reaction.joint)
            if js is None:
                js = self.devices.joints.latest()
            if js is not None:
                self._frozen_joints.setdefault(reaction.joint, js.position_rad[reaction.joint])
        if not reaction.force_valid:
            self._force_valid = False
        if reaction.stop_platform:
            sp.platform_active = False
        c = sp.contact
        if sp.arm_mode is ArmMode.CONTACT:
            if math.isnan(c.backoff_t0):
                c.start_safety_release(t, cfg.force_ramp_s, cfg.backoff_m, cfg.backoff_s)
            if reaction.retract_at_once and math.isinf(self._quick_retract_at):
                # the platform is not ours any more, or its pose is stale: nothing keeps
                # the body off the wall (the autopilot's hold or failsafe levels it, the
                # arm's own motion pitches it) and a task-space back-off computed from a
                # stale pose follows a body that is not there, so the arm folds away in
                # its own frame right after the ramp
                c.backoff_s = min(c.backoff_s, max(0.0, t + cfg.force_ramp_s - c.backoff_t0))
                self._quick_retract_at = max(t, c.release_t0 + cfg.force_ramp_s)
        elif sp.arm_mode is ArmMode.JOINT and not self.runner.in_safe_sequence and not self._quick_retracting:
            q = self.runner.obs.q_level
            sp.arm_path = QuinticSegment(t, 0.0, q, q)
        self.runner.fault(reaction)

    def _quick_retract(self, t: float) -> None:
        """Retract to the stowed posture over safety.quick_retract_s, from the arm loop.

        From the wall the tool first goes straight back, ``safety.retract_clear_m`` in the
        arm's level frame within ``safety.retract_clear_s``, and the fold to the stowed
        posture starts halfway through that (one joint path, never at rest on the way): a
        plain joint-space path starts along the wall (the tool is horizontal, so the
        wrist moves it down, not back), and the body, which nobody holds off the wall,
        pitches it back in (measured: 5.4-10.4 N after the 3 N hold on the fault matrix's
        flight with the plain path, the contact limit 5 N). Without a via posture within
        reach and the joint limits: the plain path.
        """
        self._quick_retract_at = math.inf
        sp = self.runner.setpoints
        if sp.arm_mode is ArmMode.OFF:
            return
        q = self.runner.obs.q_level
        cfg = self.safety
        duration = cfg.quick_retract_s
        via = self._clear_of_wall(q) if sp.arm_mode is ArmMode.CONTACT else None
        if via is None:
            sp.arm_path = QuinticSegment(t, duration, q, self.stow)
            what = ""
        else:
            clear_s = min(cfg.retract_clear_s, duration)
            sp.arm_path = ViaSegment(t, duration, q, self.stow, via, clear_s, 0.5 * clear_s)
            what = f", the tool {cfg.retract_clear_m * 1e3:.0f} mm back first"
        sp.arm_mode = ArmMode.JOINT
        sp.contact.end()
        self._quick_retracting = True
        self.event("reaction", f"quick retract over {duration:g} s{what}")

    def _clear_of_wall(self, q: Triple) -> Triple | None:
        """The level-frame joints [rad] with the tool ``safety.retract_clear_m`` straight
        back (-x) from where ``q`` has it, the same height and tool angle (None: out of
        reach or outside the joint limits)."""
        kin = self.control.arm.kinematics
        x, z, phi = kin.forward(q)
        try:
            via = kin.inverse(x - self.safety.retract_clear_m, z, phi, 1.0 if q[1] >= 0.0 else -1.0)
        except ValueError:
            return None
        limits = self.joint_limits_rad
        if limits is not None and not all(lo <= v <= hi for v, lo, hi in zip(via, *limits, strict=True)):
            return None
        return via


def _on_the_body(pose: Pose) -> Pose:
    """``pose`` with zero pitch and pitch rate: the arm's level frame is then the body's."""
    roll, _, yaw = pose.attitude_rad
    roll_rate, _, yaw_rate = pose.euler_rate_rad_s
    return Pose(pose.position_m, pose.velocity_m_s, (roll, 0.0, yaw), (roll_rate, 0.0, yaw_rate),
                pose.translation_velocity_m_s)
