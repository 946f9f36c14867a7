"""The onboard app: devices, fixed-rate loops, the mission, the log, systemd.

One code path for the desk and the aircraft: ``companion --sim`` builds simulated
devices (in-process, or the real drivers against the wire emulators with ``--wire``),
``companion run`` builds the real ones; both then run the same loops:

* ``physics`` (sim only): advances the simulated world;
* ``arm`` (arm.rate_hz, 1 kHz): joints + force sensor -> impedance and task-space
  NGFTSMC (or a joint-space move) -> joint torques; the safety supervisor
  (``companion.safety``) checks every device, the contact limits and the command every
  tick, and its reaction starts here, in the loop (force to zero, tool off the wall, a
  failed joint switched off, platform commands stopped), the mission's safe sequence
  finishing it;
* ``platform`` (platform.rate_hz): autopilot state -> platform NGFTSMC -> thrust and
  torques or thrust and attitude; the systemd watchdog is kicked from here, so a hung
  control loop stops it;
* the log is drained at ``app.log_rate_hz`` off the control loops (a thread in real time),
  the status line printed at ``app.status_rate_hz``.

The mission task moves the setpoints phase by phase. SIGTERM/SIGINT cancel it, which runs
the safe sequence (force to zero, retract, land or hold), flushes the log and exits 0; a
signal during the safe sequence is logged and the sequence carries on.

In simulation the profile's ``faults:`` (and ``--fault``) are injected from the physics
tick (``companion.fault_injection``).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.app_profile import AppProfile, CanJointsDevice
from companion.control.platform_controller import OutputMode, PlatformReference
from companion.control.state_predictor import SampleAge
from companion.control.trajectory import QuinticSegment
from companion.control.variants import ControllerVariant
from companion.control.wall_estimator import PenetrationMonitor, WallPositionEstimator
from companion.devices import DeviceSet, build_devices
from companion.drivers.base import (
    AttitudeSetpoint,
    FlightMode,
    ForceSample,
    JointSample,
    JointTorqueCommand,
    ThrustTorqueSetpoint,
    VehicleState,
)
from companion.faults import check_schedule
from companion.mission import Mission
from companion.mission_runner import ArmMode, MissionResult, MissionRunner
from companion.recorder import Recorder
from companion.safety import Fault, HealthSample, Reaction, SafetySupervisor
from companion.scheduler import (
    FixedRateLoop,
    LoopTiming,
    RealClock,
    Scheduler,
    VirtualClock,
    VirtualScheduler,
)
from companion.sd_notify import Notifier
from companion.study import builders
from companion.vehicle_control import ContactTarget, Pose, euler_rates_from_body_rates

if TYPE_CHECKING:
    from companion.fault_injection import FaultInjector

Triple = tuple[float, float, float]


@dataclass
class _ForceStats:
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


@dataclass
class AppOptions:
    wire: bool = False
    speed: float | None = None  # None: real time; inf: as fast as possible
    out_dir: Path | None = None
    status: bool = True
    notifier: Notifier | None = None
    status_stream: Any = field(default_factory=lambda: sys.stderr)


@dataclass
class _Lockstep:
    """The arm and platform loops run inside the physics loop (simulation only)."""

    arm: int  # physics steps per arm period
    platform: int
    arm_loop: FixedRateLoop
    platform_loop: FixedRateLoop
    sim_loop: FixedRateLoop
    k: int = 0
    arm_skipped: int = 0  # arm periods skipped by an injected overrun


class LogDirError(Exception):
    """The flight log cannot be created (the app refuses to start: exit status 2)."""


class App:
    """Wires one flight: build with a validated profile and mission, then ``await run()``."""

    def __init__(self, profile: AppProfile, mission: Mission, options: AppOptions) -> None:
        self.profile = profile
        self.mission = mission
        self.options = options
        self.devices: DeviceSet = build_devices(profile, wire=options.wire)
        self.virtual = options.speed is not None
        if self.virtual and options.wire:
            raise ValueError("--speed runs in-process only; --wire needs real time")
        # with a simulated world, time is the world's: in real time the physics loop moves
        # the clock, so a stall of the desk computer stalls the mission's time with it
        self.sim_time = self.devices.world is not None
        self.clock: VirtualClock | RealClock = (
            VirtualClock() if self.virtual or self.sim_time else RealClock()
        )
        variant = ControllerVariant(profile.app.controller)
        self.control = builders.build_vehicle_controller(profile, variant)
        arm = self.control.arm
        imp = profile.arm.impedance
        self.wall_estimator = WallPositionEstimator(
            WallPositionEstimator.series_stiffness(imp.stiffness_n_m, imp.target_stiffness_n_m),
            profile.app.wall_estimation_rate_1_s,
        )
        self.penetration = PenetrationMonitor(imp.target_stiffness_n_m)  # the wall k_t assumed
        self.out_dir = options.out_dir or Path(profile.app.log_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.recorder = Recorder(self.out_dir / "flight.mcap")
        except OSError as err:  # before anything is opened or armed
            raise LogDirError(f"--out / app.log_dir: cannot write the flight log in '{self.out_dir}': "
                              f"{err.strerror or err}") from err
        self._channels()
        self.runner = MissionRunner(
            mission,
            self.devices.autopilot,
            self.devices.joints,
            self.devices.force_sensor,
            self.clock,
            arm.kinematics,
            self._event,
            profile.app.stow_joints_rad,
            profile.app.on_stop,
            profile.app.stop_release_s,
            profile.app.stop_retract_s,
            self._preflight,
        )
        self.supervisor = SafetySupervisor(
            profile.safety, _servo_temperature_limits(profile), profile.app.on_stop)
        check_schedule(profile.faults, [p.type for p in mission.phases], options.wire)
        self.injector: FaultInjector | None = None
        if profile.faults:
            from companion.fault_injection import FaultInjector

            if self.devices.world is None:
                raise ValueError("faults: fault injection needs a simulated world")
            self.injector = FaultInjector(profile.faults, self.devices.world, self.devices.emulators,
                                          self._event)
        self._arm_loop: FixedRateLoop | None = None
        self._force_valid = True  # False once the supervisor found the force reading unusable
        self._loops_failed = False
        self._last_arm_t = math.nan  # the last arm tick [s]
        # the autopilot streams attitude and position slower than the arm loop runs
        self._attitude_age = SampleAge()
        self._position_age = SampleAge()
        self._quick_retract_at = math.inf  # when the arm loop starts a quick retract [s]
        self._arm_overruns_seen = 0
        self._arm_missed_in_a_row = 0  # arm periods missed by consecutive overrunning ticks
        self._frozen_joints: dict[int, float] = {}  # failed joint -> its last reading [rad]
        self._last_safe_torque: Triple | None = None
        self._controller_failing_since = math.nan
        self.force_stats = _ForceStats()
        self.force_peak_n = 0.0
        self._truth_counter = 0
        self._lockstep: _Lockstep | None = None
        self._last_platform_cmd: Any = None
        self._pose: Pose | None = None
        self._ticked: set[str] = set()
        self._watchdog_next = 0.0
        self._status_next = 0.0
        self._stop = asyncio.Event()
        self.ready_sent = False
        self.result: MissionResult | None = None

    # ------------------------------------------------------------------ logging
    def _channels(self) -> None:
        r = self.recorder
        self.ch_platform = r.channel(
            "/platform",
            [
                "t_s",
                "x",
                "y",
                "z",
                "x_sp",
                "y_sp",
                "z_sp",
                "roll",
                "pitch",
                "yaw",
                "roll_sp",
                "pitch_sp",
                "yaw_sp",
                "thrust_n",
                "torque_x",
                "torque_y",
                "torque_z",
            ],
        )
        self.ch_arm = r.channel(
            "/arm",
            [
                "t_s",
                "q1",
                "q2",
                "q3",
                "tau1",
                "tau2",
                "tau3",
                "tool_x",
                "tool_z",
                "tool_x_sp",
                "tool_z_sp",
                "force_n",
                "force_sp_n",
            ],
        )
        self.ch_truth = r.channel("/sim/truth", ["t_s", "force_n", "x", "y", "z", "pitch"])
        self.ch_timing = r.channel("/timing", ["t_s", "loop", "lateness_us", "exec_us", "overruns"])

    def _event(self, kind: str, text: str) -> None:
        self.recorder.event(self.clock.now(), kind, text)
        if self.options.status:
            print(f"\r[{self.clock.now():8.2f} s] {kind}: {text}".ljust(100), file=self.options.status_stream)

    # ------------------------------------------------------------------ preflight
    async def _preflight(self) -> list[str]:
        """The preflight checks (companion.preflight), waiting up to the phase's timeout."""
        from companion.preflight import run_preflight

        timeout = next((p.timeout_s for p in self.mission.phases if p.type == "preflight"), 30.0)
        result = await run_preflight(self.devices, self.profile, self.clock, timeout_s=timeout,
                                     report=lambda text: self._event("preflight", text))
        return result.problems

    # ------------------------------------------------------------------ loops
    def _measured_pose(self, vs: VehicleState | None = None) -> Pose | None:
        """The autopilot's newest state (or ``vs``) as a Pose (None before the first)."""
        if vs is None:
            vs = self.devices.autopilot.latest_state()
        if vs is None:
            return None
        return Pose(
            vs.position_m,
            vs.velocity_m_s,
            vs.attitude_rad,
            euler_rates_from_body_rates(vs.attitude_rad, vs.body_rate_rad_s),
        )

    def _arm_tick(self, t: float) -> None:
        self._ticked.add("arm")
        d = self.devices
        vs = d.autopilot.latest_state()
        measured = self._measured_pose(vs)
        js = d.joints.latest()
        if measured is None or js is None:
            return
        fs = d.force_sensor.latest()
        for reaction in self.supervisor.check(self._health(t, js, fs)):
            self._react(t, reaction)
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
        # one pose per arm period, latency-compensated when `estimation.enabled`
        last = self._last_platform_cmd
        thrust, torque = (last.thrust_n, last.torque_nm) if last is not None else (0.0, (0.0, 0.0, 0.0))
        pushing = force if self.runner.setpoints.arm_mode is ArmMode.CONTACT else 0.0
        period = 1.0 / self.profile.arm.rate_hz
        # the time since the last tick [s]: longer than a period after missed ticks
        dt = period if math.isnan(self._last_arm_t) else min(max(t - self._last_arm_t, period), 10.0 * period)
        self._last_arm_t = t
        assert vs is not None  # measured is its pose
        attitude_age = self._attitude_age.update(vs.attitude_seq if vs.attitude_seq >= 0 else vs.seq, dt)
        position_age = self._position_age.update(vs.position_seq if vs.position_seq >= 0 else vs.seq, dt)
        pose = vc.estimate(dt, measured, q_live, qd_live, thrust, torque, pushing, attitude_age, position_age)
        self._pose = pose
        q, qd = vc.predict_joints(period, pose, q, qd, force)  # across the servos' command delay
        q_level, _ = vc.level_joints(pose, q, qd)
        obs = self.runner.obs
        obs.position_m = pose.position_m
        obs.q_level = q_level
        obs.arm_base_x_m = vc.base_x(pose)[0]
        obs.force_n = force
        self.force_peak_n = max(self.force_peak_n, force)
        sp = self.runner.setpoints
        if sp.arm_mode is ArmMode.OFF:
            obs.tool_level = vc.arm.kinematics.forward(q_level)
            return
        if sp.arm_mode is ArmMode.JOINT and sp.arm_path is None:  # hold where it is until told
            sp.arm_path = QuinticSegment(t, 0.0, q_level, q_level)
        joint_torque: Triple = (math.nan, math.nan, math.nan)
        error = ""
        try:
            joint_torque = self._arm_law(t, dt, pose, q, qd, q_level, force)
        except (ArithmeticError, ValueError) as err:  # a non-finite torque, a singular Jacobian
            error = f"{type(err).__name__}: {err}"
        if self.injector is not None and self.injector.controller_nan():
            joint_torque = (math.nan, math.nan, math.nan)
        joint_torque = self._safe_torque(t, joint_torque, error)
        d.joints.send_torques(JointTorqueCommand(t, joint_torque))
        self._send_rotors(t, pose)
        force_sp = sp.desired_force(t)[0] if sp.arm_mode is ArmMode.CONTACT else 0.0
        self.ch_arm.append(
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

    def _arm_law(self, t: float, dt: float, pose: Pose, q: Triple, qd: Triple, q_level: Triple,
                 force: float) -> Triple:
        """Joint torques [N m] of the arm law for the current setpoints (joint move or contact)."""
        vc = self.control
        sp = self.runner.setpoints
        obs = self.runner.obs
        if sp.arm_mode is ArmMode.JOINT and sp.arm_path is not None:
            p, v, a = sp.arm_path.sample(t)
            cmd = vc.arm_joint_step(
                dt, pose, q, qd, force, (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])
            )
            obs.tool_level = vc.last_tool  # forward kinematics of q_level, done by the step
        else:
            if not vc.in_contact:
                self.wall_estimator.reset()
                self.penetration.reset()
            if not sp.touched and force >= sp.touch_force_n:
                # the guarded move found the wall: it is here, and the force profile starts now
                tool_x = obs.arm_base_x_m + vc.arm.kinematics.forward(q_level)[0]
                sp.wall_x_m = self.penetration.touched(tool_x, force)
                sp.force_t0 = t
                sp.touched = True
            force_sp, rate = sp.desired_force(t)
            if force_sp > 0.5 and math.isnan(sp.release_t0):
                self.wall_estimator.update(dt, force_sp, force)
            wall = sp.wall_x_m + sp.search_advance(t) + self.wall_estimator.offset_m - sp.wall_backoff(t)
            target = ContactTarget(wall, sp.tool_target[1], sp.tool_target[2], force_sp, rate)
            cmd = vc.arm_contact_step(dt, pose, q, qd, force, target)
            obs.tool_level = vc.last_tool
            search_end = sp.wall_x_m + sp.touch_travel_m
            penetration = self.penetration.update(obs.arm_base_x_m + obs.tool_level[0], search_end)
            self._contact_checks(t, force, penetration)
            if sp.in_hold_segment:
                self._hold_sample(force, force_sp)
        return cmd.torque_nm

    def _health(self, t: float, js: JointSample, fs: ForceSample | None) -> HealthSample:
        """This tick's inputs of the safety supervisor."""
        d = self.devices
        status = d.autopilot.status()
        vs = d.autopilot.latest_state()
        sp = self.runner.setpoints
        arm_loop = self._arm_loop
        if arm_loop is not None:
            missed = arm_loop.stats.overruns - self._arm_overruns_seen  # by the previous tick
            self._arm_overruns_seen = arm_loop.stats.overruns
            self._arm_missed_in_a_row = self._arm_missed_in_a_row + missed if missed else 0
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
            joint_reply_age_s=tuple(d.joints.reply_age_s(i) for i in range(d.joints.joint_count)),
            joint_error_code=js.error_code,
            joint_temperature_c=js.temperature_c,
            arm_missed_periods=self._arm_missed_in_a_row,
            autopilot_decision=status.autopilot_decision,
        )

    def _contact_checks(self, t: float, force: float, penetration_m: float) -> None:
        if not math.isnan(self.runner.setpoints.release_t0):
            return  # releasing: the limits no longer apply
        max_force, max_pen = self.runner.contact_limits
        reaction = self.supervisor.check_contact(t, force, max_force, penetration_m, max_pen)
        if reaction is not None:
            self._react(t, reaction)

    def _react(self, t: float, reaction: Reaction) -> None:
        """Start a fault reaction from the loop; the mission's safe sequence finishes it."""
        sp = self.runner.setpoints
        self._event("fault", f"{reaction.fault.value}: {reaction.reason}")
        self._event("reaction", f"{reaction.fault.value}: {reaction.describe()}")
        if reaction.joint is not None:
            sp.torque_off_joints.add(reaction.joint)
        if not reaction.force_valid:
            self._force_valid = False
        if reaction.stop_platform:
            sp.platform_active = False
        self._take_force_off(t, reaction)
        self.runner.fault(reaction)

    def _take_force_off(self, t: float, reaction: Reaction) -> None:
        """Pressing: the commanded force to zero over safety.force_ramp_s and the tool pulled
        safety.backoff_m off the wall (in task space, so the body's motion is taken out).
        Moving in joint space outside the safe sequence: stop where it is. A failed joint's
        reading is no longer used: the law holds its last value, so the other joints do not
        chase the joint as it goes limp (it sheds the force under gravity)."""
        sp = self.runner.setpoints
        cfg = self.profile.safety
        if reaction.joint is not None:
            js = self.devices.joints.latest()
            if js is not None:
                self._frozen_joints.setdefault(reaction.joint, js.position_rad[reaction.joint])
        if sp.arm_mode is ArmMode.CONTACT and math.isnan(sp.backoff_t0):
            sp.release_from_n = sp.desired_force(t)[0]
            sp.release_t0 = t
            sp.release_s = cfg.force_ramp_s
            sp.backoff_m, sp.backoff_s, sp.backoff_t0 = cfg.backoff_m, cfg.backoff_s, t
            sp.touched = True  # a guarded move towards the wall stops where it is
            if reaction.stop_platform:
                # the platform is not ours any more (and after a link loss its pose is
                # stale): nothing keeps the body off the wall, so the arm folds away in
                # joint space right after the ramp
                sp.backoff_s = cfg.force_ramp_s
                self._quick_retract_at = t + cfg.force_ramp_s
        elif sp.arm_mode is ArmMode.JOINT and not self.runner.in_safe_sequence:
            q = self.runner.obs.q_level
            sp.arm_path = QuinticSegment(t, 0.0, q, q)

    def _quick_retract(self, t: float) -> None:
        """Retract to the stowed posture over safety.quick_retract_s, from the arm loop."""
        self._quick_retract_at = math.inf
        sp = self.runner.setpoints
        if sp.arm_mode is ArmMode.OFF:
            return
        q = self.runner.obs.q_level
        duration = self.profile.safety.quick_retract_s
        sp.arm_path = QuinticSegment(t, duration, q, self.profile.app.stow_joints_rad)
        sp.arm_mode = ArmMode.JOINT
        sp.force_profile = None
        sp.release_t0 = sp.backoff_t0 = math.nan
        self._event("reaction", f"quick retract over {self.profile.safety.quick_retract_s:g} s")

    def _safe_torque(self, t: float, torque: Triple, error: str) -> Triple:
        """The torque to send [N m]: the law's; after a controller fault the last safe one
        for safety.controller_fault_hold_s, then none; switched-off joints at zero."""
        sp = self.runner.setpoints
        if not error and all(math.isfinite(x) for x in torque):
            self._controller_failing_since = math.nan
            self._last_safe_torque = torque
        else:
            reaction = self.supervisor.check_command(t, torque, error)
            if reaction is not None:
                self._react(t, reaction)
            if math.isnan(self._controller_failing_since):
                self._controller_failing_since = t
            held = t - self._controller_failing_since
            if self._last_safe_torque is not None and held <= self.profile.safety.controller_fault_hold_s:
                torque = self._last_safe_torque
            else:
                if len(sp.torque_off_joints) < 3:
                    # no arm law any more: the arm goes limp, and the platform law (which counts
                    # on a working arm) hands the vehicle to the autopilot
                    sp.torque_off_joints.update(range(3))
                    limp = Reaction(t, Fault.CONTROLLER, f"arm controller still failing after "
                                    f"{held * 1e3:.0f} ms: torque off on every joint",
                                    self.supervisor.platform_action(Fault.CONTROLLER), stop_platform=True,
                                    all_joints_off=True)
                    self._react(t, limp)
                torque = (0.0, 0.0, 0.0)
        off = sp.torque_off_joints
        if off:
            torque = (
                0.0 if 0 in off else torque[0],
                0.0 if 1 in off else torque[1],
                0.0 if 2 in off else torque[2],
            )
        return torque

    def _hold_sample(self, force_n: float, force_sp_n: float) -> None:
        st = self.force_stats
        error = force_n - force_sp_n
        st.n += 1
        st.sum_sq += error * error
        st.peak = max(st.peak, abs(error))
        world = self.devices.world
        if world is not None:
            true_error = world.plant.contact_force_n - force_sp_n
            st.sum_sq_true += true_error * true_error
            st.peak_true = max(st.peak_true, abs(true_error))

    def _send_rotors(self, t: float, pose: Pose) -> None:
        """thrust_torque mode: the platform's torques plus the arm's reaction, cancelled at
        the arm's rate, in the cycle the joint torques go out (vehicle_control)."""
        cmd = self._last_platform_cmd
        if cmd is None or not self.runner.setpoints.platform_active:
            return
        if self.control.platform.mode is OutputMode.THRUST_TORQUE:
            torque = self.control.rotor_torque(cmd.torque_nm, pose)
            self.devices.autopilot.send_thrust_torque(ThrustTorqueSetpoint(t, cmd.thrust_n, torque))

    def _platform_tick(self, t: float) -> None:
        self._ticked.add("platform")
        pose = self._pose if self._pose is not None else self._measured_pose()
        sp = self.runner.setpoints
        if pose is not None and sp.platform_active and sp.platform_path is not None:
            p, v, a = sp.platform_reference(t)
            contact = sp.arm_mode is ArmMode.CONTACT
            force_d = sp.desired_force(t)[0] if contact else 0.0
            ref = PlatformReference(p, v, a, sp.yaw_rad, force_d, in_contact=contact)
            cmd = self.control.platform_step(1.0 / self.profile.platform.rate_hz, pose, ref,
                                             reaction_feedforward=False)
            self._last_platform_cmd = cmd
            if self.control.platform.mode is OutputMode.THRUST_TORQUE:
                self._send_rotors(t, pose)
            else:
                setpoint = AttitudeSetpoint(t, cmd.thrust_n, cmd.attitude_rad)
                self.devices.autopilot.send_attitude_target(setpoint)
            self.ch_platform.append(
                t, *pose.position_m, *p, *pose.attitude_rad, *cmd.attitude_rad, cmd.thrust_n, *cmd.torque_nm
            )
        self._kick_watchdog(t)

    def _kick_watchdog(self, t: float) -> None:
        n = self.options.notifier
        if n is None:
            return
        if not self.ready_sent and {"arm", "platform"} <= self._ticked:
            n.ready("loops running")
            self.ready_sent = True
        interval = n.watchdog_interval_s
        now = time.monotonic()
        if interval is not None and now >= self._watchdog_next:
            n.watchdog()
            self._watchdog_next = now + interval

    def _physics_tick(self, t: float) -> None:
        """Advance the simulated world by one physics step.

        One step per tick, never more: when the desk computer stalls (this machine's
        hypervisor takes the CPU away for up to tens of ms), the simulated world stalls
        with the controllers instead of running open loop on a stale torque command.
        Simulation time then runs slightly behind the wall clock.
        """
        step = self.devices.physics_step
        world = self.devices.world
        if step is None or world is None:
            return
        assert self.profile.sim is not None
        step(1.0 / self.profile.sim.physics_rate_hz)
        self._truth_counter += 1
        if self._truth_counter % 10 == 0:
            plant = world.plant
            pos = plant.position_m
            self.ch_truth.append(world.t_s, plant.contact_force_n, pos[0], pos[1], pos[2],
                                 plant.attitude_rad[1])

    def _lockstep_tick(self, t: float) -> None:
        """Physics step, then the arm and platform steps due at this tick (simulation only)."""
        ls = self._lockstep
        assert ls is not None
        if self.injector is not None:  # on the app's clock, as the phase start times are
            self.injector.tick(self.clock.now(), self.runner.phase_started_s)
        self._physics_tick(t)
        world = self.devices.world
        if not self.virtual and world is not None and isinstance(self.clock, VirtualClock):
            t = world.t_s
            self.clock.advance(t)
        late = ls.sim_loop.stats.last_lateness_us
        for every, loop in ((ls.arm, ls.arm_loop), (ls.platform, ls.platform_loop)):
            if ls.k % every == 0:
                missed = 0
                if loop is ls.arm_loop and self.injector is not None:
                    # an injected overrun: each arm tick takes `factor` periods
                    factor = self.injector.arm_period_factor()
                    ls.arm_skipped += 1
                    if ls.arm_skipped < factor:
                        continue
                    missed, ls.arm_skipped = factor - 1, 0
                t0 = time.monotonic()
                loop.step(t)
                loop.stats.record(late, (time.monotonic() - t0) * 1e6, missed)
        ls.k += 1

    def _timings(self) -> list[LoopTiming]:
        extra = [] if self._lockstep is None else [self._lockstep.arm_loop.stats.summary(),
                                                   self._lockstep.platform_loop.stats.summary()]
        return self._scheduler.timing() + extra

    def _status_tick(self, _deadline: float) -> None:
        t = self.clock.now()
        if not self.options.status or t < self._status_next:
            return
        self._status_next = t + 1.0 / self.profile.app.status_rate_hz
        sp = self.runner.setpoints
        obs = self.runner.obs
        err = math.nan
        if sp.platform_path is not None and not math.isnan(obs.position_m[0]):
            err = math.dist(sp.platform_reference(t)[0], obs.position_m)
        force_sp = sp.desired_force(t)[0] if sp.arm_mode is ArmMode.CONTACT else 0.0
        timing = " ".join(
            f"{x.name} p99 {x.lateness_p99_us:.0f}us/{x.overruns}"
            for x in self._timings()
            if x.name in ("arm", "platform")
        )
        line = (
            f"t {t:7.2f} s  {sp.phase:10s} pos err {err * 1e3:7.2f} mm  force {obs.force_n:6.3f} / "
            f"{force_sp:6.3f} N  {timing}"
        )
        stream = self.options.status_stream
        if getattr(stream, "isatty", lambda: False)():
            print("\r" + line.ljust(110), end="", file=stream, flush=True)
        elif int(t) != int(t - 1.0 / self.profile.app.status_rate_hz):
            print(line, file=stream)

    def _timing_tick(self, _deadline: float) -> None:
        t = self.clock.now()
        loops = list(self._scheduler.loops)
        if self._lockstep is not None:
            loops += [self._lockstep.arm_loop, self._lockstep.platform_loop]
        for loop in loops:
            s = loop.stats
            self.ch_timing.append(t, loop.name, s.last_lateness_us, s.last_exec_us, s.overruns)

    # ------------------------------------------------------------------ run
    async def run(self) -> dict[str, Any]:
        started = time.monotonic()
        sim_started = self.clock.now()
        d = self.devices
        for start in d.start:
            await start()
        for device in (d.autopilot, d.joints, d.force_sensor):
            await device.open()
        scheduler: Scheduler | VirtualScheduler
        if self.virtual:
            assert isinstance(self.clock, VirtualClock)
            scheduler = VirtualScheduler(self.clock, self.options.speed or math.inf)
        else:
            scheduler = Scheduler()
        self._scheduler = scheduler
        if d.physics_step is not None:
            assert self.profile.sim is not None
            # on the desk the world and the two control loops run in lockstep in one loop:
            # a stall of the desk computer then stalls all three together, as it must not
            # happen that the plant runs on while its controllers are descheduled
            sim_loop = scheduler.add_loop("physics", self.profile.sim.physics_rate_hz, self._lockstep_tick)
            self._lockstep = _Lockstep(
                arm=builders.integer_ratio(
                    self.profile.sim.physics_rate_hz, self.profile.arm.rate_hz, "arm.rate_hz"),
                platform=builders.integer_ratio(
                    self.profile.sim.physics_rate_hz, self.profile.platform.rate_hz, "platform.rate_hz"),
                arm_loop=FixedRateLoop("arm", self.profile.arm.rate_hz, self._arm_tick),
                platform_loop=FixedRateLoop("platform", self.profile.platform.rate_hz, self._platform_tick),
                sim_loop=sim_loop,
            )
            self._arm_loop = self._lockstep.arm_loop
        else:
            self._arm_loop = scheduler.add_loop("arm", self.profile.arm.rate_hz, self._arm_tick)
            scheduler.add_loop("platform", self.profile.platform.rate_hz, self._platform_tick)
        scheduler.add_loop("status", self.profile.app.status_rate_hz, self._status_tick)
        scheduler.add_loop("timing", 20.0, self._timing_tick)
        if self.virtual:
            scheduler.add_loop("log", self.profile.app.log_rate_hz, lambda t: self.recorder.drain())
        loops = asyncio.ensure_future(scheduler.run(self._stop))
        drainer = None if self.virtual else asyncio.ensure_future(self._drain_in_thread())
        mission = asyncio.ensure_future(self.runner.run())
        aloop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                aloop.add_signal_handler(sig, self._on_signal, mission, sig)
        try:
            done, _ = await asyncio.wait({mission, loops}, return_when=asyncio.FIRST_COMPLETED)
            if loops in done and loops.exception() is not None:
                self._loops_failed = True
                self._event("fault", f"control loop failed: {loops.exception()!r}")
                await self._without_loops(mission)
            self.result = mission.result() if mission.done() and not mission.cancelled() else MissionResult()
            if self._loops_failed and self.result.aborted_reason in ("", "stopped"):
                self.result.aborted_reason = f"control loop failed: {loops.exception()!r}"
        finally:
            for sig in (signal.SIGTERM, signal.SIGINT):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    aloop.remove_signal_handler(sig)
            if self.options.notifier is not None:
                self.options.notifier.stopping("flight over")
            self._stop.set()
            with contextlib.suppress(Exception):
                await loops
            if drainer is not None:
                drainer.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await drainer
            for device in (d.joints, d.force_sensor, d.autopilot):
                with contextlib.suppress(Exception):
                    await device.close()
            for stop in d.stop:
                with contextlib.suppress(Exception):
                    await stop()
            self.recorder.close()
        summary = self._summary(time.monotonic() - started, self.clock.now() - sim_started)
        try:
            (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        except OSError as err:  # a full disk: the flight is over and safe; say so, do not crash
            print(f"companion: warning: summary.json not written: {err}", file=sys.stderr)
        return summary

    async def _without_loops(self, mission: asyncio.Future[Any]) -> None:
        """The control loops died: nothing runs the arm any more (and in simulation time
        stands still), so the safe sequence cannot: every joint torque off, the autopilot
        asked for ``app.on_stop``, the mission stopped."""
        d = self.devices
        try:
            await asyncio.wait_for(d.joints.disable(), 1.0)
            self._event("safe", "no control loop: torque off on every joint")
        except Exception as err:  # reported; the stop goes on
            self._event("safe", f"no control loop: servo disable failed: {err!r}")
        mode = FlightMode.LAND if self.profile.app.on_stop == "land" else FlightMode.HOLD
        self.runner.setpoints.platform_active = False
        try:
            await asyncio.wait_for(d.autopilot.set_mode(mode), 1.0)
            self._event("safe", f"no control loop: autopilot asked to {mode.value}")
        except Exception as err:  # reported; the stop goes on
            self._event("safe", f"no control loop: {mode.value} failed: {err!r}")
        mission.cancel()
        await asyncio.wait({mission}, timeout=0.5)  # wall clock: the sim clock has stopped
        if not mission.done():
            mission.cancel()  # its safe sequence waits on a clock that no longer moves
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await mission

    def _on_signal(self, mission: asyncio.Future[Any], sig: signal.Signals) -> None:
        if self.runner.in_safe_sequence and not self._loops_failed:  # it would leave the arm as it is
            self._event("signal", f"{sig.name}: the safe sequence is running; carrying on")
            return
        self._event("signal", f"{sig.name}: stopping")
        mission.cancel()

    async def _drain_in_thread(self) -> None:
        period = 1.0 / self.profile.app.log_rate_hz
        aloop = asyncio.get_running_loop()
        while True:
            await aloop.run_in_executor(None, self.recorder.drain)
            await asyncio.sleep(period)

    def _summary(self, wall_s: float, sim_s: float) -> dict[str, Any]:
        result = self.result or MissionResult()
        timing = {
            t.name: t.as_dict() for t in self._timings()
        }
        st = self.force_stats
        summary: dict[str, Any] = {
            "mission": self.mission.name,
            "phases_completed": result.phases_completed,
            "mission_complete": result.mission_complete,
            "aborted_reason": result.aborted_reason,
            # the mission stopped before its arm phase completed: nothing was flown
            "aborted_before_takeoff": bool(result.aborted_reason) and result.aborted_reason != "stopped"
            and "arm" not in result.phases_completed,
            "force_error_rms_n": st.rms(),
            "force_error_peak_n": st.peak if st.n else None,
            "force_peak_n": self.force_peak_n,
            "hold_samples": st.n,
            "loops": timing,
            "duration_s": sim_s,
            "wall_time_s": wall_s,
            "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
            "devices": self.devices.description,
            "controller": self.profile.app.controller,
            "log": str(self.out_dir / "flight.mcap"),
            "log_health": dataclasses.asdict(self.recorder.health()),
            "faults_injected": [] if self.injector is None else self.injector.applied,
            "reactions": [r.as_dict() for r in self.runner.reactions],
        }
        if self.devices.world is not None:
            summary["true_force_error_rms_n"] = st.rms(true=True)
            summary["true_force_error_peak_n"] = st.peak_true if st.n else None
        return summary


def _servo_temperature_limits(profile: AppProfile) -> tuple[float, ...]:
    """Per-joint servo temperature limits [°C]: the CAN servos' own, else safety's."""
    joints = profile.devices.joints
    if isinstance(joints, CanJointsDevice):
        return tuple(s.max_temperature_c for s in joints.servos)
    return (profile.safety.servo_max_temperature_c,) * 3


def run_app(
    profile: AppProfile,
    mission: Mission,
    options: AppOptions,
    loop_factory: Callable[[], asyncio.AbstractEventLoop] | None = None,
) -> dict[str, Any]:
    """Run one flight to the end on a fresh event loop (uvloop when installed)."""
    from companion.scheduler import new_event_loop

    loop = (loop_factory or new_event_loop)()
    # the log thread encodes JSON; by default Python lets a thread keep the GIL for 5 ms,
    # longer than a control period, so hand it back to the loops much sooner
    previous = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)
    try:
        app = App(profile, mission, options)
        return loop.run_until_complete(app.run())
    finally:
        sys.setswitchinterval(previous)
        loop.close()
