"""The onboard app: builds one flight from a profile and a mission, runs it, summarises it.

One code path for the desk and the aircraft: ``companion --sim`` builds simulated devices
(in-process, or the real drivers against the wire emulators with ``--wire``), ``companion
run`` builds the real ones; :class:`App` then wires the same pieces and only wires them:

* ``physics`` (sim only, :class:`~companion.runtime.lockstep.SimLockstep`): advances the
  simulated world and runs the two control loops in lockstep with it;
* ``arm`` (:class:`~companion.runtime.arm_loop.ArmLoop`, ``arm.rate_hz``): joints + force
  -> safety supervisor, contact tracker, arm law -> joint torques;
* ``platform`` (:class:`~companion.runtime.platform_loop.PlatformLoop`,
  ``platform.rate_hz``): pose -> platform law -> thrust and torques or thrust and
  attitude; the systemd watchdog is kicked from here, so a hung control loop stops it;
* the log drained at ``app.log_rate_hz`` off the control loops (a thread in real time),
  the status line (:class:`~companion.runtime.status.StatusLine`) at ``app.status_rate_hz``.

The mission task (:class:`~companion.mission.runner.MissionRunner`) moves the setpoints
phase by phase. SIGTERM/SIGINT cancel it, which runs the safe sequence (force to zero,
retract, land or hold), flushes the log and exits 0; a signal during the safe sequence is
logged and the sequence carries on. In simulation the profile's ``faults:`` (and
``--fault``) are injected from the physics tick (``companion.safety.injection``).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.control.variants import ControllerVariant
from companion.control.wall_estimator import PenetrationMonitor, WallPositionEstimator
from companion.drivers.base import FlightMode
from companion.flightlog.recorder import Recorder
from companion.flightlog.run_dirs import write_json_atomic
from companion.mission.contact import ContactTracker
from companion.mission.phases import Mission
from companion.mission.runner import MissionResult, MissionRunner
from companion.profiles.app_profile import AppProfile, CanJointsDevice
from companion.runtime.arm_loop import ArmDevices, ArmLoop
from companion.runtime.devices import DeviceSet, build_devices
from companion.runtime.lockstep import SimLockstep
from companion.runtime.platform_loop import LoopExchange, LoopWatchdog, PlatformLoop, RotorOutput
from companion.runtime.preflight import run_preflight
from companion.runtime.profile_checks import check_app_profile
from companion.runtime.scheduler import (
    FixedRateLoop,
    LoopTiming,
    RealClock,
    Scheduler,
    VirtualClock,
    VirtualScheduler,
)
from companion.runtime.sd_notify import Notifier
from companion.runtime.status import StatusLine
from companion.safety.faults import check_schedule
from companion.safety.supervisor import SafetySupervisor
from companion.study import builders

if TYPE_CHECKING:
    from companion.safety.injection import FaultInjector


@dataclass
class AppOptions:
    wire: bool = False
    speed: float | None = None  # None: real time; inf: as fast as possible
    out_dir: Path | None = None
    status: bool = True
    notifier: Notifier | None = None
    status_stream: Any = field(default_factory=lambda: sys.stderr)


class LogDirError(Exception):
    """The flight log cannot be created (the app refuses to start: exit status 2)."""


class App:
    """Wires one flight: build with a validated profile and mission, then ``await run()``."""

    def __init__(self, profile: AppProfile, mission: Mission, options: AppOptions) -> None:
        check_app_profile(profile)  # before anything is built, opened or armed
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
        self.control = builders.build_vehicle_controller(profile, ControllerVariant(profile.app.controller))
        self.out_dir = options.out_dir or Path(profile.app.log_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.recorder = Recorder(self.out_dir / "flight.mcap")
        except OSError as err:  # before anything is opened or armed
            raise LogDirError(f"--out / app.log_dir: cannot write the flight log in '{self.out_dir}': "
                              f"{err.strerror or err}") from err
        self._channels()
        d = self.devices
        self.runner = MissionRunner(
            mission,
            d.autopilot,
            d.joints,
            d.force_sensor,
            self.clock,
            self.control.arm.kinematics,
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
            from companion.safety.injection import FaultInjector

            if d.world is None:
                raise ValueError("faults: fault injection needs a simulated world")
            self.injector = FaultInjector(profile.faults, d.world, d.emulators, self._event)
        self.status = StatusLine(self.runner.setpoints, self.runner.obs, self.clock.now,
                                 profile.app.status_rate_hz, lambda: self._timings(), options.status_stream,
                                 options.status)
        exchange = LoopExchange()
        rotors = RotorOutput(self.control, d.autopilot, self.runner.setpoints, exchange)
        self.watchdog = LoopWatchdog(options.notifier)
        imp = profile.arm.impedance
        contact = ContactTracker(
            self.runner.setpoints.contact,
            self.control.arm.kinematics,
            WallPositionEstimator(
                WallPositionEstimator.series_stiffness(imp.stiffness_n_m, imp.target_stiffness_n_m),
                profile.app.wall_estimation_rate_1_s,
            ),
            PenetrationMonitor(imp.target_stiffness_n_m),  # the wall k_t assumed
        )
        world = d.world
        self.arm = ArmLoop(
            ArmDevices(d.autopilot, d.joints, d.force_sensor),
            self.control,
            self.runner,
            contact,
            self.supervisor,
            profile.safety,
            profile.app.stow_joints_rad,
            profile.arm.rate_hz,
            exchange,
            rotors,
            self.ch_arm,
            self._event,
            self.watchdog,
            true_force_n=None if world is None else (lambda: world.plant.contact_force_n),
            controller_nan=None if self.injector is None else self.injector.controller_nan,
            joint_limits_rad=(profile.vehicle.arm.joint_min_rad, profile.vehicle.arm.joint_max_rad),
        )
        self.platform = PlatformLoop(self.control, d.autopilot, self.runner.setpoints, exchange, rotors,
                                     profile.platform.rate_hz, self.ch_platform, self.watchdog)
        self._loops_failed = False
        self._lockstep: SimLockstep | None = None
        # called after every physics tick with its time [s] (simulation only: the fault matrix's probe)
        self.after_physics_tick: list[Callable[[float], None]] = []
        self._stop = asyncio.Event()
        self.result: MissionResult | None = None

    async def _preflight(self) -> list[str]:
        """The preflight checks (companion.runtime.preflight), waiting up to the phase's timeout."""
        timeout = next((p.timeout_s for p in self.mission.phases if p.type == "preflight"), 30.0)
        result = await run_preflight(self.devices, self.profile, self.clock, timeout_s=timeout,
                                     report=lambda text: self._event("preflight", text))
        return result.problems

    @property
    def ready_sent(self) -> bool:
        return self.watchdog.ready_sent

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
        t = self.clock.now()
        self.recorder.event(t, kind, text)
        self.status.event(t, kind, text)

    def _timings(self) -> list[LoopTiming]:
        ls = self._lockstep
        extra = [] if ls is None else [ls.arm_loop.stats.summary(), ls.platform_loop.stats.summary()]
        return self._scheduler.timing() + extra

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
        profile = self.profile
        if d.physics_step is not None:
            assert profile.sim is not None and d.world is not None
            # on the desk the world and the two control loops run in lockstep in one loop
            arm_loop = FixedRateLoop("arm", profile.arm.rate_hz, self.arm.tick)
            lockstep = SimLockstep(
                d.world,
                d.physics_step,
                profile.sim.physics_rate_hz,
                builders.integer_ratio(profile.sim.physics_rate_hz, profile.arm.rate_hz, "arm.rate_hz"),
                builders.integer_ratio(profile.sim.physics_rate_hz, profile.platform.rate_hz,
                                       "platform.rate_hz"),
                arm_loop,
                FixedRateLoop("platform", profile.platform.rate_hz, self.platform.tick),
                None if self.virtual or not isinstance(self.clock, VirtualClock) else self.clock,
                self.ch_truth,
                self.injector,
                self.runner.phase_started_s,
                self.clock.now,
                self.after_physics_tick,
                self.clock if isinstance(self.clock, VirtualClock) else None,
            )
            lockstep.sim_loop = scheduler.add_loop("physics", profile.sim.physics_rate_hz, lockstep.tick)
            self._lockstep = lockstep
        else:
            arm_loop = scheduler.add_loop("arm", profile.arm.rate_hz, self.arm.tick)
            scheduler.add_loop("platform", profile.platform.rate_hz, self.platform.tick)
        self.arm.stats = arm_loop.stats
        scheduler.add_loop("status", profile.app.status_rate_hz, self.status.tick)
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
            self.status.close()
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
            write_json_atomic(self.out_dir / "summary.json", summary)  # temp file + rename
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
        st = self.arm.force_stats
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
            "force_peak_n": self.arm.force_peak_n,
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
    from companion.runtime.scheduler import new_event_loop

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
