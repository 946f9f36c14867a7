"""Missions and force profiles: YAML files validated into frozen, typed phases.

A mission is a list of phases run in order: ``preflight``, ``arm``, ``takeoff``,
``goto``, ``approach``, ``contact``, ``release``, ``retract``, ``return``, ``land``.
Each phase has an entry condition (the vehicle state it needs: e.g. ``contact`` needs the
arm at the wall after an ``approach``), an exit condition (e.g. ``goto``: within
``tolerance_m`` for ``settle_s``) and a ``timeout_s``; on a timeout the mission aborts
into the safe sequence (force to zero, retract, hold or land) unless the phase says
``on_timeout: continue``.

The order is checked before anything flies: the phases are walked through a small
vehicle-state model and the first phase whose entry condition cannot hold is refused,
naming the file, the phase and why.

A contact phase carries a force profile of segments (``ramp``, ``step``, ``hold``,
``sine``) with a ``max_force_n`` no segment may exceed and a ``max_penetration_m`` the
fail-safe enforces at run time.
"""

from __future__ import annotations

import enum
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, model_validator

from companion.control.arm_kinematics import PlanarArmKinematics
from companion.control.trajectory import quintic_blend
from companion.profiles.profile import (
    CONFIG_DIR,
    ProfileError,
    Strict,
    Vec3,
    _f,
    load_yaml_tree,
    validate_tree,
)

if TYPE_CHECKING:
    from companion.profiles.app_profile import AppProfile

MISSION_DIR = CONFIG_DIR / "missions"


# ---------------------------------------------------------------- force profile segments
class RampSegment(Strict):
    """Quintic ramp from the current force to ``to_n`` over ``duration_s``."""

    type: Literal["ramp"]
    to_n: float = _f(unit="N", ge=0.0, le=50.0)
    duration_s: float = _f(unit="s", gt=0.0, le=600.0)


class StepSegment(Strict):
    """Step to ``to_n``, smoothed over ``rise_s`` so that it does not kick the arm."""

    type: Literal["step"]
    to_n: float = _f(unit="N", ge=0.0, le=50.0)
    rise_s: float = _f(0.05, unit="s", gt=0.0, le=5.0)


class HoldSegment(Strict):
    """Hold the current force for ``duration_s``."""

    type: Literal["hold"]
    duration_s: float = _f(unit="s", gt=0.0, le=3600.0)


class SineSegment(Strict):
    """The current force plus ``amplitude_n sin(2 pi f t)`` for ``duration_s`` (whole cycles)."""

    type: Literal["sine"]
    amplitude_n: float = _f(unit="N", gt=0.0, le=20.0)
    frequency_hz: float = _f(unit="Hz", gt=0.0, le=20.0)
    duration_s: float = _f(unit="s", gt=0.0, le=600.0)


Segment = Annotated[RampSegment | StepSegment | HoldSegment | SineSegment, Field(discriminator="type")]


class ForceProfile:
    """Desired force [N] and its rate [N/s] as a function of time in the contact phase."""

    def __init__(self, segments: list[RampSegment | StepSegment | HoldSegment | SineSegment]) -> None:
        self._pieces: list[
            tuple[float, float, float, RampSegment | StepSegment | HoldSegment | SineSegment]
        ] = []
        t, level = 0.0, 0.0
        for seg in segments:
            duration = seg.rise_s if isinstance(seg, StepSegment) else seg.duration_s
            end_level = seg.to_n if isinstance(seg, RampSegment | StepSegment) else level
            self._pieces.append((t, duration, level, seg))
            t += duration
            level = end_level
        self.duration_s = t
        self.final_n = level

    def peak_n(self) -> float:
        """Largest force the profile asks for [N]."""
        peak = 0.0
        for _, _, level, seg in self._pieces:
            if isinstance(seg, RampSegment | StepSegment):
                peak = max(peak, seg.to_n, level)
            elif isinstance(seg, SineSegment):
                peak = max(peak, level + seg.amplitude_n)
            else:
                peak = max(peak, level)
        return peak

    def segment_at(self, t: float) -> RampSegment | StepSegment | HoldSegment | SineSegment | None:
        """The segment running at ``t`` seconds into the profile (None after the end)."""
        for start, duration, _, seg in self._pieces:
            if t < start + duration:
                return seg if t >= start else None
        return None

    def sample(self, t: float) -> tuple[float, float]:
        """``(F, F_dot)`` at ``t`` seconds into the profile (the final level after the end)."""
        for start, duration, level, seg in self._pieces:
            if t < start + duration:
                tau = t - start
                if isinstance(seg, RampSegment | StepSegment):
                    b, bd, _ = quintic_blend(tau, 0.0, duration)
                    return level + (seg.to_n - level) * b, (seg.to_n - level) * bd
                if isinstance(seg, SineSegment):
                    w = 2.0 * math.pi * seg.frequency_hz
                    return level + seg.amplitude_n * math.sin(w * tau), seg.amplitude_n * w * math.cos(
                        w * tau
                    )
                return level, 0.0
        return self.final_n, 0.0


# ---------------------------------------------------------------- phases
class _Phase(Strict):
    timeout_s: float = _f(unit="s", gt=0.0, le=3600.0)
    on_timeout: Literal["abort", "continue"] = "abort"


class PreflightPhase(_Phase):
    """Checks: autopilot link and mode, servos answering and within limits, force sensor tared."""

    type: Literal["preflight"]


class ArmPhase(_Phase):
    type: Literal["arm"]


class TakeoffPhase(_Phase):
    type: Literal["takeoff"]
    altitude_m: float = _f(unit="m", gt=0.2, le=50.0)
    tolerance_m: float = _f(0.05, unit="m", gt=0.0, le=2.0)


class GotoPhase(_Phase):
    """Fly to ``position_m`` (world, z up) along a quintic at ``speed_m_s``, then settle."""

    type: Literal["goto"]
    position_m: Vec3 = _f(unit="m")
    yaw_rad: float = _f(0.0, unit="rad", ge=-math.pi, le=math.pi)
    speed_m_s: float = _f(0.5, unit="m/s", gt=0.0, le=5.0)
    tolerance_m: float = _f(0.02, unit="m", gt=0.0, le=2.0)
    settle_s: float = _f(1.0, unit="s", ge=0.0, le=60.0)


class ReturnPhase(GotoPhase):
    """Fly back; ``position_m`` defaults to the take-off point at the current altitude."""

    type: Literal["return"]  # type: ignore[assignment]
    position_m: Vec3 | None = _f(None, unit="m")  # type: ignore[assignment]


class ApproachPhase(_Phase):
    """Arm in free space (joint space) to the tool pose ``target`` at the wall."""

    type: Literal["approach"]
    target: Vec3 = _f(unit="m, m, rad", doc="tool (x, z, phi) in the level frame at the arm base")
    duration_s: float = _f(unit="s", gt=0.1, le=60.0)
    tolerance_m: float = _f(0.002, unit="m", gt=0.0, le=0.1)


class ContactPhase(_Phase):
    """Press on the wall following ``profile``; never above ``max_force_n``."""

    type: Literal["contact"]
    profile: list[Segment] = Field(min_length=1, max_length=100, description="force profile segments")
    max_force_n: float = _f(unit="N", gt=0.0, le=50.0)
    max_penetration_m: float = _f(unit="m", gt=0.0, le=0.05, doc="tool past the wall surface")
    # the wall is known only roughly (from where the approach ended): the tool moves on
    # towards it at touch_speed_m_s until the force reaches touch_force_n, and the profile
    # starts there (a guarded move: no force is asked for, and no contact pitch flown,
    # before the tool touches)
    touch_force_n: float = _f(0.3, unit="N", gt=0.0, le=5.0, doc="force that marks the touch")
    touch_speed_m_s: float = _f(0.01, unit="m/s", gt=0.0, le=0.1, doc="tool speed towards the wall")
    touch_travel_m: float = _f(0.03, unit="m", gt=0.0, le=0.2, doc="search distance past the assumed wall")

    @model_validator(mode="after")
    def _within_limit(self) -> ContactPhase:
        profile = ForceProfile(list(self.profile))
        if profile.peak_n() > self.max_force_n:
            raise ValueError(
                f"the profile reaches {profile.peak_n():g} N, above max_force_n = {self.max_force_n:g} N"
            )
        if self.touch_force_n >= self.max_force_n:
            raise ValueError(f"touch_force_n must be below max_force_n = {self.max_force_n:g} N")
        search_s = self.touch_travel_m / self.touch_speed_m_s
        if profile.duration_s + search_s > self.timeout_s:
            raise ValueError(
                f"the profile lasts {profile.duration_s:g} s and the search for the wall up to "
                f"{search_s:g} s: longer than timeout_s = {self.timeout_s:g} s"
            )
        return self

    def force_profile(self) -> ForceProfile:
        return ForceProfile(list(self.profile))


class ReleasePhase(_Phase):
    """Ramp the force down to zero over ``duration_s`` (quintic)."""

    type: Literal["release"]
    duration_s: float = _f(unit="s", gt=0.0, le=60.0)


class RetractPhase(_Phase):
    """Move the arm in joint space back to the stowed posture ``joints_rad``."""

    type: Literal["retract"]
    joints_rad: Vec3 = _f((0.0, 0.0, 0.0), unit="rad")
    duration_s: float = _f(unit="s", gt=0.1, le=60.0)


class LandPhase(_Phase):
    type: Literal["land"]


Phase = Annotated[
    PreflightPhase
    | ArmPhase
    | TakeoffPhase
    | GotoPhase
    | ReturnPhase
    | ApproachPhase
    | ContactPhase
    | ReleasePhase
    | RetractPhase
    | LandPhase,
    Field(discriminator="type"),
]


class Mission(Strict):
    name: str
    description: str = ""
    phases: list[Phase] = Field(min_length=1, max_length=200)


# ---------------------------------------------------------------- order check
class _Vehicle(enum.Enum):
    DISARMED = "disarmed on the ground"
    ARMED = "armed on the ground"
    AIRBORNE = "airborne, arm stowed"
    AT_WALL = "airborne, arm at the wall"
    PRESSING = "pressing on the wall"
    LANDED = "landed"


_NEEDS: dict[str, tuple[set[_Vehicle], str]] = {
    "preflight": ({_Vehicle.DISARMED}, "needs the vehicle disarmed on the ground"),
    "arm": ({_Vehicle.DISARMED}, "needs the vehicle disarmed on the ground"),
    "takeoff": ({_Vehicle.ARMED}, "needs an arm phase first"),
    "goto": ({_Vehicle.AIRBORNE}, "needs the vehicle airborne with the arm stowed"),
    "return": ({_Vehicle.AIRBORNE}, "needs the vehicle airborne with the arm stowed"),
    "approach": ({_Vehicle.AIRBORNE}, "needs the vehicle airborne with the arm stowed"),
    "contact": ({_Vehicle.AT_WALL, _Vehicle.PRESSING}, "needs the arm at the wall (an approach phase first)"),
    "release": ({_Vehicle.PRESSING, _Vehicle.AT_WALL}, "needs a contact phase first"),
    "retract": (
        {_Vehicle.AT_WALL},
        "needs the force released first (a release phase, or a contact ending at 0 N)",
    ),
    "land": ({_Vehicle.AIRBORNE}, "needs the vehicle airborne with the arm stowed (retract first)"),
}


def _after(phase: _Phase, state: _Vehicle) -> _Vehicle:
    kind = phase.type  # type: ignore[attr-defined]
    if kind == "arm":
        return _Vehicle.ARMED
    if kind == "takeoff":
        return _Vehicle.AIRBORNE
    if kind == "approach":
        return _Vehicle.AT_WALL
    if kind == "contact":
        assert isinstance(phase, ContactPhase)
        return _Vehicle.PRESSING if phase.force_profile().final_n > 0.0 else _Vehicle.AT_WALL
    if kind == "release":
        return _Vehicle.AT_WALL
    if kind == "retract":
        return _Vehicle.AIRBORNE
    if kind == "land":
        return _Vehicle.LANDED
    return state


def check_order(mission: Mission, source: str) -> None:
    """Refuse a mission whose phases cannot follow each other (ProfileError)."""
    state = _Vehicle.DISARMED
    for i, phase in enumerate(mission.phases):
        kind = phase.type
        allowed, why = _NEEDS[kind]
        if state not in allowed:
            order = " -> ".join(p.type for p in mission.phases)
            raise ProfileError(
                [
                    f"{source}: phases[{i}] ({kind}): {why}; the vehicle would be {state.value} "
                    f"(order: {order})"
                ]
            )
        state = _after(phase, state)
    if state not in (_Vehicle.LANDED, _Vehicle.DISARMED):
        raise ProfileError([f"{source}: phases: the mission ends {state.value}; end with a land phase"])


def mission_path(name: str) -> Path:
    candidate = Path(name)
    if candidate.suffix in (".yaml", ".yml") and candidate.exists():
        return candidate
    path = MISSION_DIR / f"{name}.yaml"
    if not path.exists():
        names = ", ".join(sorted(p.stem for p in MISSION_DIR.glob("*.yaml")))
        raise ProfileError([f"mission: unknown mission '{name}' (choose from: {names}, or a YAML file)"])
    return path


def check_targets(
    mission: Mission, source: str, profile: AppProfile, profile_source: str = "the profile"
) -> None:
    """Refuse targets the vehicle must not be sent to (ProfileError, one line each): a goto
    or return outside the profile's ``safety.geofence`` (a take-off above it, when the start
    is known: ``sim.start_position_m``), a retract posture outside the arm's joint limits
    (``vehicle.arm.joint_min_rad``/``joint_max_rad``), an approach target out of the arm's
    reach or reached only outside those limits (the elbow the approach uses)."""
    arm = profile.vehicle.arm
    fence = profile.safety.geofence
    kinematics = PlanarArmKinematics(arm.link_lengths_m)
    problems: list[str] = []
    for i, phase in enumerate(mission.phases):
        where = f"phases.{i}"
        if isinstance(phase, GotoPhase) and phase.position_m is not None:  # goto and return
            if not fence.contains(phase.position_m):
                problems.append(f"{source}: {where}.position_m ({phase.type}): {list(phase.position_m)} m is "
                                f"outside the geofence of {profile_source} (allowed: {fence.describe()})")
        elif isinstance(phase, TakeoffPhase) and profile.sim is not None:
            top = profile.sim.start_position_m[2] + phase.altitude_m
            if top > fence.max_m[2]:
                problems.append(f"{source}: {where}.altitude_m (takeoff): {phase.altitude_m:g} m above "
                                f"the start at z = {profile.sim.start_position_m[2]:g} m is above the "
                                f"geofence of {profile_source} "
                                f"(allowed: z up to {fence.max_m[2]:g} m; safety.geofence)")
        elif isinstance(phase, RetractPhase):
            problem = arm.joint_problem(phase.joints_rad, f"{where}.joints_rad")
            if problem is not None:
                problems.append(f"{source}: {problem} of {profile_source}")
        elif isinstance(phase, ApproachPhase):
            try:
                q = kinematics.inverse(*phase.target)
            except ValueError as err:
                problems.append(f"{source}: {where}.target (approach): {err} for the links "
                                f"{list(arm.link_lengths_m)} m of {profile_source}")
                continue
            problem = arm.joint_problem(q, f"{where}.target")
            if problem is not None:
                problem = problem.replace(" at ", " would be at ", 1)
                problem = problem.replace(" rad is outside ", " rad, outside ", 1)
                problems.append(f"{source}: {problem} of {profile_source}")
    if problems:
        raise ProfileError(problems)


def load_mission(
    name_or_path: str, profile: AppProfile | None = None, profile_source: str = "the profile"
) -> Mission:
    """Load, validate and order-check a mission file (ProfileError names file and field);
    with ``profile``, also its targets against the profile's limits (:func:`check_targets`)."""
    path = mission_path(name_or_path)
    mission: Mission = validate_tree(load_yaml_tree(path), str(path), Mission)
    check_order(mission, str(path))
    if profile is not None:
        check_targets(mission, str(path), profile, profile_source)
    return mission
