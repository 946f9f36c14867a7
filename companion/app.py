"""The onboard app: devices, fixed-rate loops, the mission, the log, systemd.

One code path for the desk and the aircraft: ``companion --sim`` builds simulated
devices (in-process, or the real drivers against the wire emulators with ``--wire``),
``companion run`` builds the real ones; both then run the same loops:

* ``physics`` (sim only): advances the simulated world;
* ``arm`` (arm.rate_hz, 1 kHz): joints + force sensor -> impedance and task-space
  NGFTSMC (or a joint-space move) -> joint torques; contact limits checked every tick;
* ``platform`` (platform.rate_hz): autopilot state -> platform NGFTSMC -> thrust and
  torques or thrust and attitude; the systemd watchdog is kicked from here, so a hung
  control loop stops it;
* the log is drained at ``app.log_rate_hz`` off the control loops (a thread in real time),
  the status line printed at ``app.status_rate_hz``.

The mission task moves the setpoints phase by phase. SIGTERM/SIGINT cancel it, which runs
the safe sequence (force to zero, retract, land or hold), flushes the log and exits 0.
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
from typing import Any

from companion.app_profile import AppProfile
from companion.control.platform_controller import OutputMode, PlatformReference
from companion.control.trajectory import QuinticSegment
from companion.control.variants import ControllerVariant
from companion.control.wall_estimator import PenetrationMonitor, WallPositionEstimator
from companion.devices import DeviceSet, build_devices
from companion.drivers.base import AttitudeSetpoint, JointTorqueCommand, ThrustTorqueSetpoint
from companion.mission import Mission
from companion.mission_runner import ArmMode, MissionResult, MissionRunner
from companion.recorder import Recorder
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
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.recorder = Recorder(self.out_dir / "flight.mcap")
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
        """Profile valid (it is, or we would not be here), links, servos, force sensor."""
        problems: list[str] = []
        deadline = self.clock.now() + 3.0
        d = self.devices
        while self.clock.now() < deadline:
            if (
                d.autopilot.latest_state() is not None
                and d.joints.latest() is not None
                and d.force_sensor.latest() is not None
                and d.autopilot.status().link_ok
            ):
                break
            await self.clock.sleep(0.05)
        if not d.autopilot.status().link_ok or d.autopilot.latest_state() is None:
            problems.append("autopilot: no telemetry")
        elif d.autopilot.status().armed:
            # e.g. a service restart in the air: never start a mission from the top there
            problems.append("autopilot: already armed; a mission starts disarmed on the ground")
        sample = d.joints.latest()
        if sample is None:
            problems.append("joints: no reply from the servos")
        elif any(sample.error_code):
            problems.append(f"joints: servo error codes {sample.error_code}")
        if d.force_sensor.latest() is None:
            problems.append("force sensor: not streaming")
        return problems

    # ------------------------------------------------------------------ loops
    def _measured_pose(self) -> Pose | None:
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
        measured = self._measured_pose()
        js = d.joints.latest()
        if measured is None or js is None:
            return
        fs = d.force_sensor.latest()
        force = fs.force_n[0] if fs is not None else 0.0
        q = (js.position_rad[0], js.position_rad[1], js.position_rad[2])
        qd = (js.velocity_rad_s[0], js.velocity_rad_s[1], js.velocity_rad_s[2])
        vc = self.control
        # one pose per arm period, latency-compensated when `estimation.enabled`
        last = self._last_platform_cmd
        thrust, torque = (last.thrust_n, last.torque_nm) if last is not None else (0.0, (0.0, 0.0, 0.0))
        pushing = force if self.runner.setpoints.arm_mode is ArmMode.CONTACT else 0.0
        dt = 1.0 / self.profile.arm.rate_hz
        pose = vc.estimate(dt, measured, q, qd, thrust, torque, pushing)
        self._pose = pose
        q_level, _ = vc.level_joints(pose, q, qd)
        obs = self.runner.obs
        obs.position_m = pose.position_m
        obs.q_level = q_level
        obs.arm_base_x_m = vc.base_x(pose)[0]
        obs.force_n = force
        self.force_peak_n = max(self.force_peak_n, force)
        sp = self.runner.setpoints
        force_sp = 0.0
        if sp.arm_mode is ArmMode.OFF:
            obs.tool_level = vc.arm.kinematics.forward(q_level)
            return
        if sp.arm_mode is ArmMode.JOINT and sp.arm_path is None:  # hold where it is until told
            sp.arm_path = QuinticSegment(t, 0.0, q_level, q_level)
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
        d.joints.send_torques(JointTorqueCommand(t, cmd.torque_nm))
        self._send_rotors(t, pose)
        self.ch_arm.append(
            t,
            *q,
            *cmd.torque_nm,
            vc.last_tool[0],
            vc.last_tool[1],
            vc.last_tool_ref[0],
            vc.last_tool_ref[1],
            force,
            force_sp,
        )

    def _contact_checks(self, t: float, force: float, penetration_m: float) -> None:
        max_force, max_pen = self.runner.contact_limits
        sp = self.runner.setpoints
        if (force > max_force or penetration_m > max_pen) and math.isnan(sp.release_t0):
            reason = (
                f"contact force {force:.2f} N above {max_force:g} N"
                if force > max_force
                else f"penetration {penetration_m * 1e3:.2f} mm above {max_pen * 1e3:g} mm"
            )
            # force to zero now, from this loop, not at the mission's next poll
            sp.release_from_n = sp.desired_force(t)[0]
            sp.release_t0 = t
            sp.release_s = min(self.profile.app.stop_release_s, 0.2)
            self.runner.fault(reason)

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
            self.ch_truth.append(t, plant.contact_force_n, pos[0], pos[1], pos[2], plant.attitude_rad[1])

    def _lockstep_tick(self, t: float) -> None:
        """Physics step, then the arm and platform steps due at this tick (simulation only)."""
        ls = self._lockstep
        assert ls is not None
        self._physics_tick(t)
        world = self.devices.world
        if not self.virtual and world is not None and isinstance(self.clock, VirtualClock):
            t = world.t_s
            self.clock.advance(t)
        late = ls.sim_loop.stats.last_lateness_us
        for every, loop in ((ls.arm, ls.arm_loop), (ls.platform, ls.platform_loop)):
            if ls.k % every == 0:
                t0 = time.monotonic()
                loop.step(t)
                loop.stats.record(late, (time.monotonic() - t0) * 1e6, 0)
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
        else:
            scheduler.add_loop("arm", self.profile.arm.rate_hz, self._arm_tick)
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
                mission.cancel()
                self._event("fault", f"control loop failed: {loops.exception()!r}")
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await mission
            self.result = mission.result() if mission.done() and not mission.cancelled() else MissionResult()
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
        (self.out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary

    def _on_signal(self, mission: asyncio.Future[Any], sig: signal.Signals) -> None:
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
        }
        if self.devices.world is not None:
            summary["true_force_error_rms_n"] = st.rms(true=True)
            summary["true_force_error_peak_n"] = st.peak_true if st.n else None
        return summary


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
