"""The safety supervisor: device health and loop health against the profile's limits.

Pure: the app hands it one :class:`HealthSample` per arm tick (and each arm command to
:meth:`SafetySupervisor.check_command`); it keeps the little state the rules need (when a
sample stream last moved, since when the battery is low) and returns a :class:`Reaction`
for every fault it sees for the first time. It never reads a clock, touches a device or
logs; the app applies the reaction from the control loop and logs it.

Rules (thresholds from ``safety:`` in the app profile, :class:`SafetyCfg`):

* ``link_loss``: the autopilot reports its link down (heartbeat), or no new vehicle state
  for ``telemetry_timeout_s`` (or a non-finite one) -> force to zero, the arm folded;
  no more platform setpoints, the autopilot asked to hold, and after
  ``link_loss_action_after_s`` to hold or land (as configured);
* ``pose_stale``: pressing on the wall (``HealthSample.pressing``) and no new vehicle
  state for ``contact_pose_stale_s``, much shorter than ``telemetry_timeout_s``: the arm
  works from a pose that no longer moves while the body does (the autopilot's hold or
  failsafe levels it), so the force goes to zero and the arm folds away in its own frame
  at once, before the link loss is declared; the platform is still flown until then;
* ``pilot_takeover``: armed, the companion flying the platform, and the autopilot leaves
  offboard after having been in it -> force to zero, the arm folded; never command the
  platform again. The same, whatever the companion is doing, when the autopilot reports
  a mode it took by itself (``AutopilotStatus.autopilot_decision``: a failsafe such as
  PX4's offboard-loss RTL): the companion never countermands it with a hold or a land;
  platform again. With the driver's last request (``commanded_modes``/``commanded_seq``):
  also any armed mode that is not the one the companion last asked for, once the asked
  mode had been reported (a pilot's switch during a hold or a landing too);
* ``unexpected_disarm``: the companion's last request was "armed", the vehicle had
  climbed ``airborne_height_m`` above where it armed, and it reports disarmed outside a
  LAND the companion asked for or the autopilot reports -> force to zero, the arm folded;
  the platform is nobody's to command (PILOT);
* ``telemetry_implausible``: the driver refused ``telemetry.implausible_run`` vehicle
  states in a row as physically impossible, or ``telemetry.implausible_count`` within
  ``telemetry.implausible_window_s`` (forged or corrupted attitude/position) -> like a
  link loss: no more platform setpoints (the pose cannot be trusted), the arm folded, the
  autopilot asked to hold (``safety.reactions.telemetry_implausible``);
* ``contact_force`` / ``penetration``: above the contact phase's ``max_force_n`` /
  ``max_penetration_m`` -> force to zero within ``force_to_zero_s``, retract;
* ``force_sensor``: no new sample for ``force_stale_s``, a non-finite reading, or a jump
  above ``force_jump_n`` between two consecutive samples -> retract, ignoring the reading;
* ``servo``: a joint silent for ``servo_silent_s``, reporting an error code, or above its
  maximum temperature -> torque off on that joint, retract the others; the platform to
  the autopilot (the companion's law counts on a working arm: a limp link swinging under
  the body makes it diverge);
* ``controller``: a non-finite joint torque (or the law raised) -> the last safe command,
  then retract; still failing after ``controller_fault_hold_s``: torque off on every joint
  and the platform to the autopilot (the app reports that as a second reaction);
* ``loop_overrun``: the arm loop missed ``overrun_streak`` periods in a row (one stall, or
  consecutive ticks each overrunning); the platform to the autopilot (the loops that fly
  it are late);
* ``joint_implausible`` / ``force_implausible``: the servo / force-sensor driver did not
  believe ``implausible_count`` samples within ``implausible_window_s`` (a leaky count of
  ``HealthSample.joint_implausible`` / ``force_implausible``: replies a joint cannot have
  sent, readings faster or steeper than the sensor, strangers' frames on the devices' IDs)
  -> force to zero, retract (the force reading no longer used after ``force_implausible``);
  the drivers keep the last believed sample, so one forged frame is only counted;
* ``battery_low``: below ``battery_min_v`` for ``battery_low_s``;
* ``geofence``: the measured position outside the configured box.

After the arm is safe the platform gets the fault's configured action
(``safety.reactions``): ``land``, ``hold``, or ``on_stop`` (the app's ``app.on_stop``);
after a pilot takeover it is always left to the pilot. After the faults in
:data:`HANDED_OVER` the companion stops sending platform setpoints at once, asks the
autopilot to hold and the arm folds in joint space after the force ramp.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from companion.drivers.base import FlightMode

if TYPE_CHECKING:
    from companion.profiles.app_profile import SafetyCfg

Triple = tuple[float, float, float]


class Fault(enum.Enum):
    """What the supervisor detected."""

    LINK_LOSS = "link_loss"
    PILOT_TAKEOVER = "pilot_takeover"
    CONTACT_FORCE = "contact_force"
    PENETRATION = "penetration"
    FORCE_SENSOR = "force_sensor"
    SERVO = "servo"
    CONTROLLER = "controller"
    LOOP_OVERRUN = "loop_overrun"
    BATTERY_LOW = "battery_low"
    GEOFENCE = "geofence"
    JOINT_IMPLAUSIBLE = "joint_implausible"
    FORCE_IMPLAUSIBLE = "force_implausible"
    TELEMETRY_IMPLAUSIBLE = "telemetry_implausible"
    UNEXPECTED_DISARM = "unexpected_disarm"
    POSE_STALE = "pose_stale"


HANDED_OVER = frozenset({"link_loss", "pilot_takeover", "servo", "loop_overrun", "telemetry_implausible",
                         "unexpected_disarm"})
"""Faults after which the companion stops flying the platform at once (Fault values): its
pose is stale, the pilot has it, or its law (which counts on a working arm and on the
loops' timing) cannot be trusted; the arm then folds quickly (safety.quick_retract_s)."""


class PlatformAction(enum.Enum):
    """What the autopilot is told once the arm is safe."""

    ON_STOP = "on_stop"  # the app's app.on_stop (land or hold)
    HOLD = "hold"
    LAND = "land"
    PILOT = "pilot"  # nothing: the pilot has the vehicle


@dataclass(frozen=True, slots=True)
class Reaction:
    """One detected fault and what to do about it.

    ``t_s`` [s]: when it was detected (the app's clock). ``joint``: the joint to switch
    off (servo faults). ``stop_platform``: stop sending platform setpoints at once.
    ``force_valid``: False when the force reading must no longer be used (sensor faults).
    ``platform_after_s`` [s]: the platform action waits this long after ``t_s``.
    ``all_joints_off``: the arm law failed for good: every joint is switched off.
    """

    t_s: float
    fault: Fault
    reason: str
    platform: PlatformAction
    joint: int | None = None
    stop_platform: bool = False
    force_valid: bool = True
    platform_after_s: float = 0.0
    all_joints_off: bool = False

    @property
    def retract_at_once(self) -> bool:
        """In contact, the arm folds away right after the force ramp, without the task-space
        back-off: the platform is no longer the companion's (nothing keeps the body off the
        wall) or the pose the back-off would be computed from is stale."""
        return self.stop_platform or self.fault is Fault.POSE_STALE

    def describe(self) -> str:
        """The reaction in words, e.g. 'force to zero, retract; then land'."""
        arm = (
            "torque off on every joint"
            if self.all_joints_off
            else f"torque off joint {self.joint}, force to zero, retract the others"
            if self.joint is not None
            else "last safe command, force to zero, retract"
            if self.fault is Fault.CONTROLLER
            else "force to zero, retract"
        )
        if self.platform is PlatformAction.PILOT:
            then = "platform left to the pilot"
        elif self.platform_after_s > 0.0:
            then = f"stop commanding the platform; {self.platform.value} after {self.platform_after_s:g} s"
        elif self.stop_platform:
            then = f"stop commanding the platform; {self.platform.value}"
        else:
            then = f"then {self.platform.value}"
        return f"{arm}; {then}"

    def as_dict(self) -> dict[str, object]:
        return {
            "t_s": self.t_s,
            "fault": self.fault.value,
            "reason": self.reason,
            "reaction": self.describe(),
            "platform": self.platform.value,
            "joint": self.joint,
        }


@dataclass(frozen=True, slots=True)
class HealthSample:
    """Everything the supervisor looks at in one arm tick (units in the names).

    Sequence numbers are the devices' own (``None`` before the first sample); ages are on
    each device's clock. ``commanding_platform``: the companion sends platform setpoints.
    ``arm_active``: the servos are in torque mode under the arm loop. ``pressing``: the
    arm is in a contact (the guarded move or the force profile) and not releasing it.
    ``arm_missed_periods``: arm periods missed by the latest run of overrunning ticks.
    ``joint_implausible`` / ``force_implausible``: the joints' / force sensor's
    ``DeviceHealth.implausible`` (samples the driver did not believe so far, cumulative).

    Optional (None: the rule that needs it is off; a backend without them passes None):
    ``telemetry_implausible``: vehicle states the driver refused as implausible so far;
    ``telemetry_implausible_run``: refused in a row (MavlinkAutopilot.link_status()).
    ``commanded_armed`` / ``commanded_modes`` / ``commanded_seq``: the driver's record of
    the companion's last request (MavlinkAutopilot.last_commanded(): armed, modes_ok, seq).
    """

    t_s: float
    link_ok: bool
    telemetry_seq: int | None
    armed: bool
    mode: FlightMode
    commanding_platform: bool
    battery_v: float
    position_m: Triple | None
    force_seq: int | None
    force_n: float
    arm_active: bool
    joint_reply_age_s: Sequence[float]
    joint_error_code: Sequence[int]
    joint_temperature_c: Sequence[float]
    arm_missed_periods: int
    autopilot_decision: str = ""  # AutopilotStatus.autopilot_decision
    joint_implausible: int = 0
    force_implausible: int = 0
    telemetry_implausible: int | None = None
    telemetry_implausible_run: int | None = None
    commanded_armed: bool | None = None
    commanded_modes: frozenset[FlightMode] | None = None
    commanded_seq: int | None = None
    pressing: bool = False


@dataclass
class _Streams:
    """When each watched stream last produced something new [s, app clock]."""

    telemetry_seq: int | None = None
    telemetry_t: float = math.nan
    link_seen: bool = False
    force_seq: int | None = None
    force_t: float = math.nan
    force_last_n: float = math.nan
    offboard_seen: bool = False
    battery_low_since: float = math.nan
    arm_active_since: float = math.nan
    # leaky counts of implausible samples: (level, last cumulative count, last time)
    joint_implausible: list[float] = field(default_factory=lambda: [0.0, 0.0, math.nan])
    force_implausible: list[float] = field(default_factory=lambda: [0.0, 0.0, math.nan])
    implausible_t0: float = math.nan
    implausible_n0: int = 0
    commanded_seq: int | None = None
    commanded_confirmed: bool = False
    armed_seen: bool = False
    arm_height_m: float = math.nan
    airborne: bool = False
    reported: set[tuple[Fault, int | None]] = field(default_factory=set)


class SafetySupervisor:
    """Evaluates :class:`HealthSample` s against :class:`SafetyCfg` (see module docstring).

    ``max_temperature_c``: per-joint servo limit [°C] (the profile's servo settings).
    ``on_stop``: what ``on_stop`` in ``safety.reactions`` means (the app's ``app.on_stop``).
    """

    def __init__(self, cfg: SafetyCfg, max_temperature_c: Sequence[float], on_stop: str = "land") -> None:
        self.cfg = cfg
        self.max_temperature_c = tuple(max_temperature_c)
        self.on_stop = PlatformAction(on_stop)
        self._s = _Streams()

    # ------------------------------------------------------------------ helpers
    def _new(self, t: float, fault: Fault, reason: str, joint: int | None = None,
             force_valid: bool = True) -> Reaction | None:
        key = (fault, joint)
        if key in self._s.reported:
            return None
        self._s.reported.add(key)
        platform = self.platform_action(fault)
        after = 0.0
        stop_platform = fault.value in HANDED_OVER
        if fault in (Fault.PILOT_TAKEOVER, Fault.UNEXPECTED_DISARM):
            platform = PlatformAction.PILOT
        elif fault is Fault.LINK_LOSS:
            after = self.cfg.link_loss_action_after_s
        return Reaction(t, fault, reason, platform, joint, stop_platform, force_valid, after)

    def platform_action(self, fault: Fault) -> PlatformAction:
        """The configured platform action of ``fault`` (``on_stop`` resolved)."""
        platform = PlatformAction(getattr(self.cfg.reactions, fault.value, "on_stop"))
        return self.on_stop if platform is PlatformAction.ON_STOP else platform

    @property
    def reported(self) -> frozenset[tuple[Fault, int | None]]:
        """Every (fault, joint) reported so far."""
        return frozenset(self._s.reported)

    # ------------------------------------------------------------------ rules
    def check(self, h: HealthSample) -> list[Reaction]:
        """New reactions for this tick (each fault, per joint for servos, reported once)."""
        out = [
            r
            for r in (
                *self._link(h),
                self._takeover(h),
                self._force_sensor(h),
                *self._servos(h),
                self._overrun(h),
                self._battery(h),
                self._geofence(h),
                self._implausible(h, Fault.JOINT_IMPLAUSIBLE, "servo replies", h.joint_implausible,
                                  self._s.joint_implausible),
                self._implausible(h, Fault.FORCE_IMPLAUSIBLE, "force-sensor readings/frames",
                                  h.force_implausible, self._s.force_implausible),
                self._telemetry_implausible(h),
                self._commanded_mode(h),
                self._disarm(h),
            )
            if r is not None
        ]
        return out

    def check_command(self, t: float, torque_nm: Sequence[float], error: str = "") -> Reaction | None:
        """A controller fault if the arm law raised (``error``) or a torque is not finite."""
        if not error and all(math.isfinite(x) for x in torque_nm):
            return None
        what = error or f"non-finite joint torque {tuple(torque_nm)!r}"
        return self._new(t, Fault.CONTROLLER, f"arm controller output invalid: {what}")

    def _link(self, h: HealthSample) -> list[Reaction | None]:
        s, cfg = self._s, self.cfg
        out: list[Reaction | None] = []
        if h.link_ok:
            s.link_seen = True
        elif s.link_seen:
            out.append(self._new(h.t_s, Fault.LINK_LOSS, "autopilot link lost (no heartbeat)"))
        if h.position_m is not None and not all(math.isfinite(v) for v in h.position_m):
            out.append(self._new(h.t_s, Fault.LINK_LOSS, f"vehicle telemetry not finite: {h.position_m!r}"))
        if h.telemetry_seq is not None and h.telemetry_seq != s.telemetry_seq:
            s.telemetry_seq, s.telemetry_t = h.telemetry_seq, h.t_s
        elif s.telemetry_seq is not None and h.t_s - s.telemetry_t > cfg.telemetry_timeout_s:
            out.append(self._new(
                h.t_s, Fault.LINK_LOSS,
                f"no vehicle telemetry for {h.t_s - s.telemetry_t:.3f} s "
                f"(limit {cfg.telemetry_timeout_s:g} s)"))
        elif s.telemetry_seq is not None and h.pressing and h.t_s - s.telemetry_t > cfg.contact_pose_stale_s:
            out.append(self._new(
                h.t_s, Fault.POSE_STALE,
                f"pressing on a pose {(h.t_s - s.telemetry_t) * 1e3:.1f} ms old "
                f"(limit {cfg.contact_pose_stale_s * 1e3:g} ms)"))
        return out

    def _takeover(self, h: HealthSample) -> Reaction | None:
        s = self._s
        if h.armed and h.autopilot_decision:
            return self._new(h.t_s, Fault.PILOT_TAKEOVER,
                             f"the autopilot's own decision, not countermanded: {h.autopilot_decision}")
        if not (h.commanding_platform and h.armed):
            return None
        if h.mode is FlightMode.OFFBOARD:
            s.offboard_seen = True
            return None
        if h.commanded_modes is not None and h.mode in h.commanded_modes:
            return None  # the companion asked for it (the driver's record)
        if s.offboard_seen and h.link_ok:
            return self._new(h.t_s, Fault.PILOT_TAKEOVER,
                             f"autopilot left offboard for {h.mode.value} while the companion flew it")
        return None

    def check_contact(self, t: float, force_n: float, max_force_n: float, penetration_m: float,
                      max_penetration_m: float) -> Reaction | None:
        """While pressing (before any release): the contact phase's limits [N, m]."""
        if force_n > max_force_n:
            return self._new(t, Fault.CONTACT_FORCE, f"contact force {force_n:.2f} N above {max_force_n:g} N")
        if penetration_m > max_penetration_m:
            return self._new(t, Fault.PENETRATION, f"penetration {penetration_m * 1e3:.2f} mm above "
                                                   f"{max_penetration_m * 1e3:g} mm")
        return None

    def _force_sensor(self, h: HealthSample) -> Reaction | None:
        s, cfg = self._s, self.cfg
        if h.force_seq is None:
            return None
        if h.force_seq != s.force_seq:
            previous = s.force_last_n
            s.force_seq, s.force_t, s.force_last_n = h.force_seq, h.t_s, h.force_n
            if not math.isfinite(h.force_n):
                return self._new(h.t_s, Fault.FORCE_SENSOR, f"force reading {h.force_n!r}",
                                 force_valid=False)
            if math.isfinite(previous) and abs(h.force_n - previous) > cfg.force_jump_n:
                return self._new(
                    h.t_s, Fault.FORCE_SENSOR,
                    f"force jumped {h.force_n - previous:+.2f} N in one sample "
                    f"(limit {cfg.force_jump_n:g} N)", force_valid=False)
            return None
        if h.t_s - s.force_t > cfg.force_stale_s:
            return self._new(
                h.t_s, Fault.FORCE_SENSOR,
                f"no force sample for {(h.t_s - s.force_t) * 1e3:.1f} ms "
                f"(limit {cfg.force_stale_s * 1e3:g} ms)", force_valid=False)
        return None

    def _servos(self, h: HealthSample) -> list[Reaction | None]:
        s, cfg = self._s, self.cfg
        if not h.arm_active:
            s.arm_active_since = math.nan
            return []
        if math.isnan(s.arm_active_since):
            s.arm_active_since = h.t_s
        settled = h.t_s - s.arm_active_since > cfg.servo_silent_s
        out: list[Reaction | None] = []
        for i, age in enumerate(h.joint_reply_age_s):
            if settled and age > cfg.servo_silent_s:
                out.append(self._new(h.t_s, Fault.SERVO, f"joint {i} silent for {age * 1e3:.0f} ms "
                                     f"(limit {cfg.servo_silent_s * 1e3:g} ms)", joint=i))
            elif i < len(h.joint_error_code) and h.joint_error_code[i]:
                out.append(self._new(h.t_s, Fault.SERVO,
                                     f"joint {i} reports error code {h.joint_error_code[i]}", joint=i))
            elif i < len(h.joint_temperature_c) and i < len(self.max_temperature_c) and (
                h.joint_temperature_c[i] > self.max_temperature_c[i]
            ):
                out.append(self._new(
                    h.t_s, Fault.SERVO,
                    f"joint {i} at {h.joint_temperature_c[i]:.0f} °C "
                    f"(limit {self.max_temperature_c[i]:g} °C)", joint=i))
        return out

    def _overrun(self, h: HealthSample) -> Reaction | None:
        if h.arm_missed_periods >= self.cfg.overrun_streak:
            return self._new(h.t_s, Fault.LOOP_OVERRUN,
                             f"arm loop missed {h.arm_missed_periods} periods in a row "
                             f"(limit {self.cfg.overrun_streak})")
        return None

    def _battery(self, h: HealthSample) -> Reaction | None:
        s, cfg = self._s, self.cfg
        if not (math.isfinite(h.battery_v) and h.battery_v < cfg.battery_min_v):
            s.battery_low_since = math.nan
            return None
        if math.isnan(s.battery_low_since):
            s.battery_low_since = h.t_s
        if h.t_s - s.battery_low_since >= cfg.battery_low_s:
            return self._new(h.t_s, Fault.BATTERY_LOW,
                             f"battery {h.battery_v:.2f} V below {cfg.battery_min_v:g} V "
                             f"for {cfg.battery_low_s:g} s")
        return None

    def _implausible(self, h: HealthSample, fault: Fault, what: str, count: int,
                     state: list[float]) -> Reaction | None:
        """A leaky count: each newly counted implausible sample adds 1, the level drains at
        ``implausible_count / implausible_window_s`` per second; at ``implausible_count``
        it is a fault (a burst of that many, or a sustained rate above it)."""
        cfg = self.cfg
        level, last_count, last_t = state
        if not math.isnan(last_t):
            level = max(0.0, level - (h.t_s - last_t) * cfg.implausible_count / cfg.implausible_window_s)
        new = count - last_count
        if new > 0:
            level += new
        state[0], state[1], state[2] = level, float(count), h.t_s
        if new > 0 and level >= cfg.implausible_count:
            return self._new(
                h.t_s, fault,
                f"{what} not believed: {count} so far, {level:.0f} within about "
                f"{cfg.implausible_window_s:g} s (limit {cfg.implausible_count})",
                force_valid=fault is not Fault.FORCE_IMPLAUSIBLE)
        return None

    def _geofence(self, h: HealthSample) -> Reaction | None:
        p = h.position_m
        if p is None or not all(math.isfinite(v) for v in p):
            return None
        lo, hi = self.cfg.geofence.min_m, self.cfg.geofence.max_m
        for axis, name in enumerate("xyz"):
            if not lo[axis] <= p[axis] <= hi[axis]:
                return self._new(h.t_s, Fault.GEOFENCE,
                                 f"{name} = {p[axis]:.2f} m outside the geofence "
                                 f"[{lo[axis]:g}, {hi[axis]:g}] m")
        return None

    def _telemetry_implausible(self, h: HealthSample) -> Reaction | None:
        s, lim = self._s, self.cfg.telemetry
        if h.telemetry_implausible is None:
            return None
        run = h.telemetry_implausible_run or 0
        if run >= lim.implausible_run:
            return self._new(h.t_s, Fault.TELEMETRY_IMPLAUSIBLE,
                             f"{run} implausible vehicle states in a row (limit {lim.implausible_run})")
        if math.isnan(s.implausible_t0) or h.t_s - s.implausible_t0 > lim.implausible_window_s:
            s.implausible_t0, s.implausible_n0 = h.t_s, h.telemetry_implausible
        n = h.telemetry_implausible - s.implausible_n0
        if n >= lim.implausible_count:
            return self._new(h.t_s, Fault.TELEMETRY_IMPLAUSIBLE,
                             f"{n} implausible vehicle states within {lim.implausible_window_s:g} s "
                             f"(limit {lim.implausible_count})")
        return None

    def _commanded_mode(self, h: HealthSample) -> Reaction | None:
        s = self._s
        if h.commanded_modes is None or h.commanded_seq is None:
            return None
        if h.commanded_seq != s.commanded_seq:
            s.commanded_seq, s.commanded_confirmed = h.commanded_seq, False
        if not (h.armed and h.link_ok):
            return None
        if h.mode in h.commanded_modes:
            s.commanded_confirmed = True
            return None
        if not s.commanded_confirmed:
            return None  # the request is not shown yet (heartbeats are 1 Hz)
        asked = "/".join(sorted(m.value for m in h.commanded_modes))
        return self._new(h.t_s, Fault.PILOT_TAKEOVER,
                         f"autopilot switched to {h.mode.value}; the companion last asked for {asked}")

    def _disarm(self, h: HealthSample) -> Reaction | None:
        s = self._s
        if h.commanded_armed is None:
            return None
        z = h.position_m[2] if h.position_m is not None and math.isfinite(h.position_m[2]) else math.nan
        if h.armed:
            if not s.armed_seen:
                s.armed_seen, s.arm_height_m, s.airborne = True, z, False
            elif math.isnan(s.arm_height_m):
                s.arm_height_m = z
            if z - s.arm_height_m >= self.cfg.airborne_height_m:
                s.airborne = True
            return None
        if not h.link_ok:
            return None  # the armed bit is stale: decide when the heartbeat is back
        was_airborne = s.armed_seen and s.airborne
        landing = h.mode is FlightMode.LAND or (
            h.commanded_modes is not None and FlightMode.LAND in h.commanded_modes)
        if was_airborne and h.commanded_armed and not landing:
            return self._new(h.t_s, Fault.UNEXPECTED_DISARM,
                             f"autopilot disarmed in flight (mode {h.mode.value}); the companion "
                             "neither asked for a disarm nor a landing")
        s.armed_seen = s.airborne = False
        return None
