"""Fault injection schedule: the ``faults:`` list of an app profile and ``--fault``.

Each entry names a fault ``kind``, when it starts (``at_s`` seconds after the flight
starts, or after the first start of ``after_phase``), how long it lasts (``duration_s``;
null: to the end of the flight) and the kind's own parameters::

    faults:
      - {kind: force_stale, after_phase: contact, at_s: 1.5, duration_s: 0.5}
      - {kind: servo_error, at_s: 20.0, joint: 1, code: 3}

On the command line: ``--fault KIND@T[:DURATION][,KEY=VALUE...]`` with ``T`` in seconds
or ``PHASE+SECONDS``, e.g. ``--fault servo_error@contact+2:1,joint=2,code=3``.

The kinds and what each does in the simulation (``companion.safety.injection`` applies
them, in-process or through the wire emulators):

==========================  ====================================================================
``link_loss``               the autopilot link is gone: no heartbeat, telemetry or commands
``telemetry_loss``          no vehicle state messages (heartbeats go on)
``pilot_takeover``          the pilot switches the autopilot out of offboard (``mode``)
``contact_force``           the wall surges ``surge_m`` towards the tool within ``duration_s``
``penetration``             the wall gives way ``give_m`` within ``duration_s``
``force_stale``             the force sensor sends nothing
``force_nan``               the force sensor reads NaN (in-process only: CAN carries int16)
``force_jump``              the force reading jumps by ``jump_n``
``servo_silent``            servo ``joint`` stops answering
``servo_error``             servo ``joint`` reports error ``code``
``servo_over_temperature``  servo ``joint`` reports ``temperature_c``
``controller_nan``          the arm controller's output is NaN (``duration_s`` 0: one tick)
``arm_overrun``             every arm tick takes ``period_factor`` periods
``companion_stall``         (in-process only) the whole companion stops for ``duration_s``: no
                            loop, mission step or log drain runs while the world, the
                            autopilot and the servos go on (a stalled Raspberry Pi)
``battery_low``             the autopilot reports ``voltage_v``
``geofence``                a gust ``force_n`` (world frame) pushes the vehicle
``telemetry_forged``        (in-process only) a forger in the autopilot's name sends, just before
                            each genuine vehicle state, one with roll ``roll_rad`` and the
                            position off by ``position_offset_m`` (world frame)
``servo_forged``            a rogue answers in servo ``joint``'s name: ``position_rad`` (joint
                            frame), ``temperature_c``, ``per_tick`` forged replies per physics step
                            (``--wire``: a CAN participant; in-process: just before each reading)
``can_flood``               (``--wire`` only) a rogue CAN participant sends ``frames_per_tick``
                            random frames per physics step on the force sensor's frame IDs
``force_forged``            a rogue sends well-formed readings in the force sensor's name:
                            ``force_n`` (sensor frame), one per physics step, sent just before
                            the sensor's own (``--wire``: a CAN participant)
==========================  ====================================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, get_args

from pydantic import Field, model_validator

from companion.profiles.profile import ProfileError, Strict, Vec3, _f, parse_yaml, validate_tree

PhaseName = Literal[
    "preflight", "arm", "takeoff", "goto", "approach", "contact", "release", "retract", "return", "land"
]


class _Fault(Strict):
    """When a fault starts; ``device``: the profile device that must be simulated."""

    device: ClassVar[str] = "autopilot"
    on_wire: ClassVar[bool] = True
    not_on_wire_because: ClassVar[str] = "the CAN sensor sends int16 counts"
    in_process: ClassVar[bool] = True  # False: needs a real wire (a CAN bus) to act on

    at_s: float = _f(unit="s", ge=0.0, le=3600.0, doc="start, after the flight's start or after_phase")
    after_phase: PhaseName | None = Field(
        None, description="count at_s from the first start of this phase (null: from the flight's start)")

    def needs_device(self) -> str:
        return self.device

    def duration(self) -> float:
        """How long the fault lasts [s] (inf: to the end of the flight)."""
        value = getattr(self, "duration_s", None)
        return math.inf if value is None else float(value)


class _Lasting(_Fault):
    duration_s: float | None = _f(None, unit="s", ge=0.0, le=3600.0, doc="null: to the end of the flight")


class LinkLossFault(_Lasting):
    kind: Literal["link_loss"]


class TelemetryLossFault(_Lasting):
    kind: Literal["telemetry_loss"]


class PilotTakeoverFault(_Fault):
    kind: Literal["pilot_takeover"]
    mode: Literal["hold", "manual"] = Field(
        "hold", description="the mode the pilot switches to: hold (position mode) or manual")


class ContactForceFault(_Fault):
    kind: Literal["contact_force"]
    surge_m: float = _f(0.002, unit="m", gt=0.0, le=0.05, doc="the wall moves this far towards the tool")
    duration_s: float = _f(0.01, unit="s", gt=0.0, le=10.0, doc="time of that motion")


class PenetrationFault(_Fault):
    kind: Literal["penetration"]
    give_m: float = _f(0.01, unit="m", gt=0.0, le=0.1, doc="the wall gives way this far")
    duration_s: float = _f(0.05, unit="s", gt=0.0, le=10.0, doc="time of that motion")


class ForceStaleFault(_Lasting):
    device: ClassVar[str] = "force_sensor"
    kind: Literal["force_stale"]


class ForceNanFault(_Lasting):
    device: ClassVar[str] = "force_sensor"
    on_wire: ClassVar[bool] = False
    kind: Literal["force_nan"]


class ForceJumpFault(_Lasting):
    device: ClassVar[str] = "force_sensor"
    kind: Literal["force_jump"]
    jump_n: float = _f(20.0, unit="N", ge=-500.0, le=500.0, doc="added to the reading")

    @model_validator(mode="after")
    def _nonzero(self) -> ForceJumpFault:
        if self.jump_n == 0.0:
            raise ValueError("jump_n: must not be 0")
        return self


class _ServoFault(_Lasting):
    device: ClassVar[str] = "joints"
    joint: int = _f(1, unit="-", ge=0, le=2, doc="joint index, base joint 0")


class ServoSilentFault(_ServoFault):
    kind: Literal["servo_silent"]


class ServoErrorFault(_ServoFault):
    kind: Literal["servo_error"]
    code: int = _f(1, unit="-", ge=1, le=255, doc="error code the servo reports")


class ServoOverTemperatureFault(_ServoFault):
    kind: Literal["servo_over_temperature"]
    temperature_c: float = _f(95.0, unit="degC", ge=-40.0, le=250.0)


class TelemetryForgedFault(_Lasting):
    on_wire: ClassVar[bool] = False
    not_on_wire_because: ClassVar[str] = ("it forges the in-process autopilot's states; the attack suite "
                                          "forges MAVLink frames on the wire")
    kind: Literal["telemetry_forged"]
    roll_rad: float = _f(3.0, unit="rad", ge=-math.pi, le=math.pi, doc="the roll the forged states report")
    position_offset_m: Vec3 = _f((0.5, 0.0, 0.0), unit="m",
                                 doc="the forged position's offset from the true one (world frame)")


class ServoForgedFault(_ServoFault):
    kind: Literal["servo_forged"]
    position_rad: float = _f(0.0, unit="rad", ge=-12.5, le=12.5,
                             doc="the joint angle the forged replies report")
    temperature_c: float = _f(40.0, unit="degC", ge=-40.0, le=215.0, doc="the temperature they report")
    per_tick: int = _f(1, unit="frames", ge=1, le=100, doc="forged replies per physics step")


class CanFloodFault(_Lasting):
    device: ClassVar[str] = "force_sensor"
    in_process: ClassVar[bool] = False
    kind: Literal["can_flood"]
    frames_per_tick: int = _f(10, unit="frames", ge=1, le=1000, doc="random frames per physics step")


class ForceForgedFault(_Lasting):
    device: ClassVar[str] = "force_sensor"
    kind: Literal["force_forged"]
    force_n: Vec3 = _f((0.0, 0.0, 0.0), unit="N", doc="the force the forged readings report (sensor frame)")


class ControllerNanFault(_Fault):
    kind: Literal["controller_nan"]
    duration_s: float = _f(0.0, unit="s", ge=0.0, le=3600.0, doc="0: one arm tick")


class ArmOverrunFault(_Fault):
    kind: Literal["arm_overrun"]
    period_factor: int = _f(3, unit="periods", ge=2, le=1000, doc="each arm tick takes this many periods")
    duration_s: float = _f(0.1, unit="s", gt=0.0, le=3600.0)


class CompanionStallFault(_Fault):
    on_wire: ClassVar[bool] = False
    not_on_wire_because: ClassVar[str] = (
        "with --wire the drivers read their sockets inside the physics step, which a stall does not stop")
    kind: Literal["companion_stall"]
    duration_s: float = _f(3.0, unit="s", gt=0.0, le=60.0, doc="how long nothing of the companion runs")


class BatteryLowFault(_Lasting):
    kind: Literal["battery_low"]
    voltage_v: float = _f(13.0, unit="V", ge=0.0, le=100.0)


class GeofenceFault(_Fault):
    kind: Literal["geofence"]
    force_n: Vec3 = _f((0.0, -30.0, 0.0), unit="N", doc="gust on the vehicle, world frame")
    duration_s: float = _f(2.0, unit="s", gt=0.0, le=600.0)


FAULT_MODELS: tuple[type[_Fault], ...] = (
    LinkLossFault, TelemetryLossFault, PilotTakeoverFault, ContactForceFault, PenetrationFault,
    ForceStaleFault, ForceNanFault, ForceJumpFault, ServoSilentFault, ServoErrorFault,
    ServoOverTemperatureFault, ControllerNanFault, ArmOverrunFault, CompanionStallFault, BatteryLowFault,
    GeofenceFault,
    ServoForgedFault, CanFloodFault, ForceForgedFault, TelemetryForgedFault,
)
FAULT_KINDS: tuple[str, ...] = tuple(
    str(get_args(m.model_fields["kind"].annotation)[0]) for m in FAULT_MODELS)

InjectedFault = Annotated[
    LinkLossFault
    | TelemetryLossFault
    | PilotTakeoverFault
    | ContactForceFault
    | PenetrationFault
    | ForceStaleFault
    | ForceNanFault
    | ForceJumpFault
    | ServoSilentFault
    | ServoErrorFault
    | ServoOverTemperatureFault
    | ControllerNanFault
    | ArmOverrunFault
    | CompanionStallFault
    | BatteryLowFault
    | GeofenceFault
    | ServoForgedFault
    | CanFloodFault
    | ForceForgedFault
    | TelemetryForgedFault,
    Field(discriminator="kind"),
]


class _OneFault(Strict):
    fault: InjectedFault


# ---------------------------------------------------------------- the command line
def parse_fault_arg(arg: str) -> dict[str, Any]:
    """``KIND@T[:DURATION][,KEY=VALUE...]`` as a raw fault entry (validated later).

    Raises ProfileError naming ``--fault`` and what is wrong.
    """
    where = f"--fault {arg!r}"
    head, *pairs = _split_params(arg)
    kind, sep, when = head.partition("@")
    kind = kind.strip()
    if not sep or not kind or not when.strip():
        raise ProfileError([f"{where}: expected KIND@T[:DURATION][,KEY=VALUE...], e.g. force_stale@12.5:0.5"])
    if kind not in FAULT_KINDS:
        raise ProfileError([f"{where}: unknown fault kind '{kind}' (choose from: {', '.join(FAULT_KINDS)})"])
    entry: dict[str, Any] = {"kind": kind}
    start, colon, duration = when.partition(":")
    phase, plus, offset = start.partition("+")
    if plus:
        entry["after_phase"] = phase.strip()
        start = offset
    entry["at_s"] = _number(start, where, "T")
    if colon:
        entry["duration_s"] = _number(duration, where, "DURATION")
    for pair in pairs:
        key, eq, raw = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ProfileError([f"{where}: expected KEY=VALUE after a comma, got {pair!r}"])
        if key in entry:
            raise ProfileError([f"{where}: {key} given twice"])
        entry[key] = parse_yaml(raw, f"{where}: {key}")
    return entry


def _strip(problem: str, prefixes: Sequence[str], replacement: str) -> str:
    for prefix in prefixes:
        if problem.startswith(prefix):
            return replacement + problem[len(prefix):]
    return problem


def _split_params(text: str) -> list[str]:
    """Split on commas outside brackets: ``force_n=[0, 20, 0],duration_s=1``."""
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += c in "[{"
        depth -= c in "]}"
        if c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def _number(text: str, where: str, name: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ProfileError([f"{where}: {name} must be a number of seconds, got {text.strip()!r}"]) from None
    if not math.isfinite(value):
        raise ProfileError([f"{where}: {name} must be finite, got {text.strip()!r}"])
    return value


def validate_fault_args(args: Sequence[str]) -> list[dict[str, Any]]:
    """Parse and validate each ``--fault`` argument; raw entries for the profile's ``faults``.

    Raises ProfileError with one line per problem, naming the argument and the field.
    """
    entries = []
    for arg in args:
        entry = parse_fault_arg(arg)
        where = f"--fault {arg!r}"
        try:
            validate_tree({"fault": entry}, where, _OneFault)
        except ProfileError as err:  # name the field, not the wrapper's path to it
            prefixes = (f"{where}: fault.{entry['kind']}.", f"{where}: fault.")
            raise ProfileError([_strip(p, prefixes, f"{where}: ") for p in err.problems]) from None
        entries.append(entry)
    return entries


# ---------------------------------------------------------------- checks and times
def check_schedule(
    faults: Sequence[_Fault], phases: Sequence[str], wire: bool, source: str = "faults"
) -> None:
    """Refuse faults whose phase the mission does not have, or that cannot go on the wire."""
    problems = []
    for i, f in enumerate(faults):
        kind = getattr(f, "kind", "?")
        if f.after_phase is not None and f.after_phase not in phases:
            problems.append(f"{source}.{i} ({kind}): after_phase: the mission has no {f.after_phase} phase "
                            f"(phases: {', '.join(phases)})")
        if wire and not f.on_wire:
            problems.append(f"{source}.{i} ({kind}): cannot be sent on the wire ({f.not_on_wire_because}); "
                            "run it in-process, without --wire")
        if not wire and not f.in_process:
            problems.append(f"{source}.{i} ({kind}): acts on the CAN bus; run it with --wire")
    if problems:
        raise ProfileError(problems)


@dataclass(frozen=True, slots=True)
class ScheduledFault:
    """One fault with its start resolved [s, app clock]."""

    index: int
    spec: _Fault
    start_s: float

    @property
    def kind(self) -> str:
        return str(getattr(self.spec, "kind", "?"))

    @property
    def end_s(self) -> float:
        return self.start_s + self.spec.duration()


def start_time(spec: _Fault, phase_starts: Mapping[str, float]) -> float | None:
    """When ``spec`` starts [s], or None while its phase has not started yet."""
    if spec.after_phase is None:
        return spec.at_s
    t0 = phase_starts.get(spec.after_phase)
    return None if t0 is None else t0 + spec.at_s


def describe(spec: _Fault) -> str:
    """A one-line text of a fault entry, e.g. 'servo_error joint=1 code=3 for 0.5 s'."""
    params = spec.model_dump(exclude={"kind", "at_s", "after_phase", "duration_s"})
    text = " ".join(f"{k}={v}" for k, v in params.items())
    duration = spec.duration()
    lasting = "" if not hasattr(spec, "duration_s") else (
        " to the end" if math.isinf(duration) else f" for {duration:g} s")
    return f"{getattr(spec, 'kind', '?')}{(' ' + text) if text else ''}{lasting}"
