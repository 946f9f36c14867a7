"""Runs a mission: phases in order, each with its entry action, exit condition and timeout.

The fixed-rate loops (companion.runtime) read :class:`Setpoints` every tick; the mission task
changes them phase by phase and waits on the app's clock for each exit condition. Phases
that need the autopilot (arm, land) await its commands. On a timeout (``on_timeout:
abort``), a fault or a stop request the mission ends in the safe sequence: ramp the force
to zero, retract the arm, then hold or land.

A fault comes from the safety supervisor as a :class:`~companion.safety.supervisor.Reaction`: the arm
loop has already started it (the force to zero and the tool off the wall, a failed joint
switched off, platform commands stopped); the safe sequence finishes it: retract, and the
reaction's platform action (the autopilot told to land or hold, at once or after
``platform_after_s``, retried while the link is down; nothing at all after a pilot
takeover), at once when the reaction hands the platform over, else after the retract.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Protocol

from companion.control.arm_kinematics import PlanarArmKinematics
from companion.control.trajectory import QuinticSegment
from companion.drivers.base import (
    Autopilot,
    CommandTimeoutError,
    DriverError,
    FlightMode,
    ForceSensor,
    JointActuators,
    LinkLostError,
)
from companion.mission.contact import ContactState
from companion.mission.phases import (
    ApproachPhase,
    ArmPhase,
    ContactPhase,
    GotoPhase,
    HoldSegment,
    LandPhase,
    Mission,
    PreflightPhase,
    ReleasePhase,
    RetractPhase,
    ReturnPhase,
    TakeoffPhase,
)
from companion.safety.supervisor import PlatformAction, Reaction

log = logging.getLogger(__name__)

LANDED_WITHIN_S = 30.0  # the safe sequence's LAND: disarmed within this [s], or it reports it
Triple = tuple[float, float, float]


class Clock(Protocol):
    def now(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


class ArmMode(enum.Enum):
    OFF = "off"  # torque off (before enable, after disable)
    JOINT = "joint"  # joint-space move or hold
    CONTACT = "contact"  # impedance + task space against the wall


@dataclass
class Setpoints:
    """What the loops fly right now; written by the mission task, read by the loops."""

    platform_active: bool = False  # the companion commands the platform (offboard)
    platform_path: QuinticSegment | None = None
    yaw_rad: float = 0.0
    arm_mode: ArmMode = ArmMode.OFF
    arm_path: QuinticSegment | None = None  # level-frame joint angles [rad]
    contact: ContactState = field(default_factory=ContactState)  # the contact phase's own state
    phase: str = "idle"
    # joints switched off by the safety supervisor: the arm loop sends them zero torque
    torque_off_joints: set[int] = field(default_factory=set)

    def platform_reference(self, t: float) -> tuple[Triple, Triple, Triple]:
        assert self.platform_path is not None
        p, v, a = self.platform_path.sample(t)
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])

    def desired_force(self, t: float) -> tuple[float, float]:
        """Desired contact force [N] and rate [N/s] at ``t`` (zero outside a contact)."""
        if self.arm_mode is not ArmMode.CONTACT:
            return 0.0, 0.0
        return self.contact.desired_force(t)


@dataclass
class Observations:
    """The newest measurements the mission's exit conditions look at (set by the loops)."""

    position_m: Triple = (math.nan, math.nan, math.nan)
    arm_base_x_m: float = math.nan
    tool_level: Triple = (math.nan, math.nan, math.nan)  # tool (x, z, phi) in the level frame
    q_level: Triple = (0.0, 0.0, 0.0)
    force_n: float = 0.0


class MissionAborted(Exception):
    """A phase timed out (on_timeout: abort) or a fault stopped the mission."""


@dataclass
class MissionResult:
    phases_completed: list[str] = field(default_factory=list)
    mission_complete: bool = False
    aborted_reason: str = ""


class MissionRunner:
    """Phase-by-phase execution of a :class:`Mission` against the three devices."""

    def __init__(
        self,
        mission: Mission,
        autopilot: Autopilot,
        joints: JointActuators,
        force: ForceSensor,
        clock: Clock,
        kinematics: PlanarArmKinematics,
        event: Callable[[str, str], None],
        stow_joints_rad: Triple,
        on_stop: str = "land",
        stop_release_s: float = 1.0,
        stop_retract_s: float = 2.0,
        preflight: Callable[[], Awaitable[list[str]]] | None = None,
    ) -> None:
        self.mission = mission
        self.autopilot = autopilot
        self.joints = joints
        self.force = force
        self.clock = clock
        self.kinematics = kinematics
        self.event = event
        self.stow = stow_joints_rad
        self.on_stop = on_stop
        self.stop_release_s = stop_release_s
        self.stop_retract_s = stop_retract_s
        self.preflight_checks = preflight
        self.setpoints = Setpoints()
        self.obs = Observations()
        self.result = MissionResult()
        self.home: Triple = (0.0, 0.0, 0.0)
        self._deadline = math.inf
        self._fault: str | None = None
        self.contact_limits: tuple[float, float] = (math.inf, math.inf)  # max force [N], penetration [m]
        self.reactions: list[Reaction] = []  # every fault the safety supervisor reported
        self.in_safe_sequence = False
        self.phase_started_s: dict[str, float] = {}  # first start of each phase type [s]
        self.command_retry_s = 30.0  # how long the safe sequence retries an unanswered command

    # ------------------------------------------------------------------ top level
    async def run(self) -> MissionResult:
        """Fly every phase; on abort or cancellation, the safe sequence."""
        try:
            for index, phase in enumerate(self.mission.phases):
                self.setpoints.phase = phase.type
                self.phase_started_s.setdefault(phase.type, self.clock.now())
                self.event("phase", f"{index}: {phase.type} started")
                self._deadline = self.clock.now() + phase.timeout_s
                try:
                    await getattr(self, f"_phase_{phase.type}")(phase)
                except MissionTimeout:
                    if phase.on_timeout == "continue":
                        self.event(
                            "timeout", f"{phase.type} timed out after {phase.timeout_s:g} s; continuing"
                        )
                    else:
                        raise MissionAborted(f"{phase.type} timed out after {phase.timeout_s:g} s") from None
                self.result.phases_completed.append(phase.type)
                self.event("phase", f"{index}: {phase.type} done")
            self.result.mission_complete = True
        except MissionAborted as err:
            self.result.aborted_reason = str(err)
            self.event("abort", str(err))
            await self.safe_sequence(str(err))
        except asyncio.CancelledError:
            self.result.aborted_reason = "stopped"
            self.event("stop", "stop requested: safe sequence")
            await self.safe_sequence("stop requested")
        return self.result

    def fault(self, reason: str | Reaction) -> None:
        """Called by a loop: the mission stops at its next poll and runs the safe sequence
        (a reaction arriving during the safe sequence only changes its platform action)."""
        if isinstance(reason, Reaction):
            self.reactions.append(reason)
            reason = f"{reason.fault.value}: {reason.reason}"
        if self._fault is None and not self.in_safe_sequence:
            self._fault = reason

    async def _wait_until(self, condition: Callable[[], bool], period_s: float = 0.02) -> None:
        """Poll ``condition`` on the app's clock until it holds or the phase times out."""
        while not condition():
            if self._fault is not None and not self.in_safe_sequence:
                raise MissionAborted(self._fault)
            if self.clock.now() > self._deadline:
                raise MissionTimeout
            await self.clock.sleep(period_s)

    async def _call(self, what: str, coro: Awaitable[None]) -> None:
        try:
            await coro
        except DriverError as err:
            raise MissionAborted(f"{what}: {err}") from err

    # ------------------------------------------------------------------ phases
    async def _phase_preflight(self, phase: PreflightPhase) -> None:
        # servos answer only when commanded (MIT protocol): enable them and hold the arm
        # where it is first, then check every device, then tare the force sensor
        await self._call("servo enable", self.joints.enable())
        self.setpoints.arm_path = None
        self.setpoints.arm_mode = ArmMode.JOINT
        if self.preflight_checks is not None:
            problems = await self.preflight_checks()
            if problems:
                raise MissionAborted("preflight: " + "; ".join(problems))
        q = self.obs.q_level
        self.setpoints.arm_path = QuinticSegment(self.clock.now(), 0.5, q, self.stow)
        await self._call("force sensor tare", self.force.tare())

    async def _phase_arm(self, phase: ArmPhase) -> None:
        p = self.obs.position_m
        self.home = p
        # stream setpoints (hold where we are) before asking for offboard, as PX4 requires
        self.setpoints.platform_path = QuinticSegment(self.clock.now(), 0.0, p, p)
        self.setpoints.platform_active = True
        await self.clock.sleep(1.2)
        # armed in the offboard-capable mode itself (PX4 OFFBOARD with the stream running,
        # ArduCopter GUIDED: both allow arming there), never armed in another mode first
        await self._call("offboard", self.autopilot.set_mode(FlightMode.OFFBOARD))
        await self._call("arm", self.autopilot.arm())

    async def _fly_to(self, target: Triple, speed_m_s: float, tolerance_m: float, settle_s: float) -> None:
        now = self.clock.now()
        path = self.setpoints.platform_path
        start = path.sample(now)[0] if path is not None else self.obs.position_m
        distance = math.dist(start, target)
        duration = max(1.0, 1.875 * distance / speed_m_s)  # quintic peak speed = 1.875 x mean
        self.setpoints.platform_path = QuinticSegment(now, duration, tuple(start), target)
        end = now + duration
        settled_since: list[float] = []

        def arrived() -> bool:
            t = self.clock.now()
            if t < end or math.dist(self.obs.position_m, target) > tolerance_m:
                settled_since.clear()
                return False
            if not settled_since:
                settled_since.append(t)
            return t - settled_since[0] >= settle_s

        await self._wait_until(arrived)

    async def _phase_takeoff(self, phase: TakeoffPhase) -> None:
        x, y, _ = self.home
        await self._fly_to((x, y, self.home[2] + phase.altitude_m), 0.5, phase.tolerance_m, 0.5)

    async def _phase_goto(self, phase: GotoPhase) -> None:
        self.setpoints.yaw_rad = phase.yaw_rad
        await self._fly_to(phase.position_m, phase.speed_m_s, phase.tolerance_m, phase.settle_s)

    async def _phase_return(self, phase: ReturnPhase) -> None:
        target = phase.position_m or (self.home[0], self.home[1], self.obs.position_m[2])
        await self._fly_to(target, phase.speed_m_s, phase.tolerance_m, phase.settle_s)

    async def _phase_approach(self, phase: ApproachPhase) -> None:
        goal = self.kinematics.inverse(*phase.target)
        now = self.clock.now()
        self.setpoints.arm_path = QuinticSegment(now, phase.duration_s, self.obs.q_level, goal)
        self.setpoints.arm_mode = ArmMode.JOINT
        end = now + phase.duration_s

        def reached() -> bool:
            tool = self.obs.tool_level
            return (
                self.clock.now() >= end
                and math.hypot(tool[0] - phase.target[0], tool[1] - phase.target[1]) <= phase.tolerance_m
            )

        await self._wait_until(reached)
        # the wall is where the tool reached it; fixed in the world from now on
        self.setpoints.contact.wall_x_m = self.obs.arm_base_x_m + phase.target[0]
        self.setpoints.contact.tool_target = phase.target

    async def _phase_contact(self, phase: ContactPhase) -> None:
        profile = phase.force_profile()
        sp = self.setpoints
        c = sp.contact
        c.start(self.clock.now(), profile, phase.touch_force_n, phase.touch_speed_m_s, phase.touch_travel_m)
        sp.arm_mode = ArmMode.CONTACT
        self.contact_limits = (phase.max_force_n, phase.max_penetration_m)
        search_end = c.touch_t0 + phase.touch_travel_m / phase.touch_speed_m_s
        await self._wait_until(lambda: c.touched or self.clock.now() >= search_end)
        if self._fault is not None:  # a fault reaction stopped the search
            raise MissionAborted(self._fault)
        if not c.touched:
            raise MissionAborted(f"no wall within {phase.touch_travel_m * 1e3:g} mm of where it was assumed")
        self.event("contact", f"touched the wall at {c.wall_x_m:.4f} m")

        def done() -> bool:
            t = self.clock.now() - c.force_t0
            c.in_hold_segment = isinstance(profile.segment_at(t), HoldSegment)
            return t >= profile.duration_s

        await self._wait_until(done)
        c.in_hold_segment = False

    async def _release(self, duration_s: float) -> None:
        sp = self.setpoints
        if sp.arm_mode is not ArmMode.CONTACT:
            return
        now = self.clock.now()
        sp.contact.start_release(now, duration_s)
        end = now + duration_s
        await self._wait_until(lambda: self.clock.now() >= end)

    async def _phase_release(self, phase: ReleasePhase) -> None:
        await self._release(phase.duration_s)

    async def _retract(self, joints: Triple, duration_s: float) -> None:
        sp = self.setpoints
        c = sp.contact
        if sp.arm_mode is ArmMode.CONTACT:  # released: back off the wall first
            if math.isnan(c.backoff_t0):  # (a fault reaction starts its own from the arm loop)
                c.release_from_n = 0.0
                c.backoff_t0 = self.clock.now()
            end = c.backoff_t0 + c.backoff_s
            await self._wait_until(lambda: self.clock.now() >= end)
        now = self.clock.now()
        path = sp.arm_path
        if sp.arm_mode is ArmMode.JOINT and path is not None and path.end == tuple(joints) and (
            path.t0 + path.duration > now
        ):  # already on its way there (a quick retract the arm loop started): let it finish
            end = path.t0 + path.duration
            await self._wait_until(lambda: self.clock.now() >= end)
            return
        sp.arm_path = QuinticSegment(now, duration_s, self.obs.q_level, joints)
        sp.arm_mode = ArmMode.JOINT
        c.end()
        end = now + duration_s
        await self._wait_until(lambda: self.clock.now() >= end)

    async def _phase_retract(self, phase: RetractPhase) -> None:
        await self._retract(phase.joints_rad, phase.duration_s)

    async def _phase_land(self, phase: LandPhase) -> None:
        self.setpoints.platform_active = False
        await self._call("land", self.autopilot.set_mode(FlightMode.LAND))
        await self._wait_until(lambda: not self.autopilot.status().armed, 0.05)
        await self._call("servo disable", self.joints.disable())
        self.setpoints.arm_mode = ArmMode.OFF

    # ------------------------------------------------------------------ safety
    async def safe_sequence(self, reason: str) -> None:
        """Force to zero, retract, then the platform action (each step bounded in time).

        Without a fault reaction (a stop request, a timeout) the force ramps down over
        ``stop_release_s`` and the platform gets ``on_stop``; after a reaction the arm loop
        has already taken the force off and the platform gets the reaction's action.
        """
        self.in_safe_sequence = True
        self._deadline = math.inf
        self._fault = None
        # the platform step runs once the arm is retracted, or at once (while the arm
        # retracts) when a reaction hands the platform over
        arm_done = asyncio.Event()
        platform = asyncio.ensure_future(self._platform_when_due(arm_done))
        try:
            await self._safe_arm(reason, arm_done)
            await platform
        except (DriverError, MissionTimeout) as err:
            self.event("safe", f"safe sequence platform step failed: {err}")
        finally:
            platform.cancel()  # done by now, unless the sequence itself was cancelled

    async def _safe_arm(self, reason: str, arm_done: asyncio.Event) -> None:
        """The arm part of the safe sequence; ``arm_done`` set at its end, whatever happens."""
        sp = self.setpoints
        try:
            c = sp.contact
            if sp.arm_mode is ArmMode.CONTACT and math.isnan(c.backoff_t0):
                self.event("safe", f"{reason}: force to zero over {self.stop_release_s:g} s")
                await self._release(self.stop_release_s)
            elif sp.arm_mode is ArmMode.CONTACT:
                self.event("safe", f"{reason}: force to zero in {c.release_s * 1e3:.0f} ms, tool "
                                   f"{c.backoff_m * 1e3:.0f} mm off the wall in {c.backoff_s:g} s")
            if sp.arm_mode in (ArmMode.CONTACT, ArmMode.JOINT):
                self.event("safe", f"retract the arm over {self.stop_retract_s:g} s")
                await self._retract(self.stow, self.stop_retract_s)
        except (DriverError, MissionTimeout) as err:
            self.event("safe", f"safe sequence arm step failed: {err}")
        finally:
            arm_done.set()

    async def _platform_when_due(self, arm_done: asyncio.Event) -> None:
        """The platform step once the arm is done, or as soon as a reaction hands it over."""
        await self._wait_until(lambda: arm_done.is_set() or any(r.stop_platform for r in self.reactions))
        await self._safe_platform()

    def platform_plan(self) -> tuple[PlatformAction, float]:
        """The platform action of the reactions so far and the time [s] to start it:
        a pilot takeover wins, then land, then hold; none: ``on_stop`` at once."""
        if not self.reactions:
            return PlatformAction(self.on_stop), -math.inf
        rank = (PlatformAction.PILOT, PlatformAction.LAND, PlatformAction.HOLD, PlatformAction.ON_STOP)
        action = min((r.platform for r in self.reactions), key=rank.index)
        if action is PlatformAction.ON_STOP:
            action = PlatformAction(self.on_stop)
        start = max(r.t_s + r.platform_after_s for r in self.reactions)
        return action, start

    async def _safe_platform(self) -> None:
        """The platform step of the safe sequence: leave it to the pilot, or land or hold.

        After a link loss the autopilot is asked to hold at once (retried while the link is
        down) and the reaction's action follows at its time."""
        sp = self.setpoints
        action, start = self.platform_plan()
        if action is PlatformAction.PILOT:
            sp.platform_active = False
            self.event("safe", "platform left to the pilot: no more commands to the autopilot")
            return
        status = self.autopilot.status()
        if not status.armed:
            return
        if status.autopilot_decision:  # a failsafe the autopilot took: its decision stands
            sp.platform_active = False
            self.event("safe", f"platform left to the autopilot: {status.autopilot_decision}")
            return
        if self.clock.now() < start:
            sp.platform_active = False
            self.event("safe", f"hold now, {action.value} at {start:.2f} s")
            await self._command_mode(FlightMode.HOLD, start)
            await self._wait_until(
                lambda: self.clock.now() >= start or self.platform_plan()[0] is PlatformAction.PILOT)
            await self._safe_platform()  # the plan as it is now (a later fault may have changed it)
            return
        mode = FlightMode.LAND if action is PlatformAction.LAND else FlightMode.HOLD
        self.event("safe", "land" if mode is FlightMode.LAND else "hold position")
        sp.platform_active = False
        if not await self._command_mode(mode, self.clock.now() + self.command_retry_s):
            raise CommandTimeoutError(f"{mode.value}: no answer for {self.command_retry_s:g} s")
        if self.autopilot.status().autopilot_decision:
            return  # not sent: the autopilot's own failsafe has the vehicle, and lands it or not
        if mode is FlightMode.LAND:
            landed_by = self.clock.now() + LANDED_WITHIN_S
            while self.autopilot.status().armed:
                if self.clock.now() > landed_by:
                    raise MissionTimeout(f"still armed {LANDED_WITHIN_S:g} s after LAND was accepted")
                await self.clock.sleep(0.05)

    async def _command_mode(self, mode: FlightMode, until_s: float) -> bool:
        """Ask for ``mode``, retrying every 0.1 s while the link does not carry it, until
        ``until_s`` [s]; True once accepted."""
        retries = 0
        while True:
            decision = self.autopilot.status().autopilot_decision
            if decision:  # a failsafe the autopilot took: never countermanded
                self.event("safe", f"{mode.value} not sent: {decision}")
                return True
            try:
                await self.autopilot.set_mode(mode)
            except (CommandTimeoutError, LinkLostError) as err:
                if retries == 0:
                    self.event("safe", f"{mode.value}: {err}; retrying")
                retries += 1
                if self.clock.now() >= until_s:
                    return False
                await self.clock.sleep(0.1)
                continue
            if retries:
                self.event("safe", f"{mode.value} accepted after {retries} retries")
            return True


class MissionTimeout(Exception):
    """The current phase ran past its timeout_s."""
