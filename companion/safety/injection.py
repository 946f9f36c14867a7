"""Applies a fault schedule (``companion.safety.faults``) to the simulation, tick by tick.

The app calls :meth:`FaultInjector.tick` once per physics step (simulation only). Each
fault starts when its time comes and is undone when its ``duration_s`` has passed.
Where it lands:

* in-process (``--sim``): the :class:`~companion.sim.world.SimWorld` hooks (the sim
  backends read the world); ``telemetry_forged``, ``servo_forged`` and ``force_forged``
  install the world's forgers, whose samples the in-process backends receive just before
  each genuine one and pass through the drivers' plausibility gates;
* with ``--wire``: the wire emulators for what travels on a wire (the vehicle emulator's
  link, telemetry, mode and battery; the servo emulators' replies, error codes and
  temperatures; the force-sensor emulator's stream), the world for what is physical (the
  wall, a gust, a load on the force sensor); ``servo_forged``, ``can_flood`` and ``force_forged``
  put a :class:`~companion.sim.can_devices.RogueCanParticipant` on the emulators' CAN channel.

``controller_nan``, ``arm_overrun`` and ``companion_stall`` act on the app itself: the app
asks :meth:`FaultInjector.controller_nan` and :meth:`FaultInjector.arm_period_factor` each
arm tick, and the lockstep asks :meth:`FaultInjector.stall_end_s` each physics tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from companion.control.trajectory import quintic_blend
from companion.drivers.base import FlightMode
from companion.safety.faults import (
    ArmOverrunFault,
    BatteryLowFault,
    CanFloodFault,
    CompanionStallFault,
    ContactForceFault,
    ControllerNanFault,
    ForceForgedFault,
    ForceJumpFault,
    GeofenceFault,
    PenetrationFault,
    PilotTakeoverFault,
    ScheduledFault,
    ServoErrorFault,
    ServoForgedFault,
    ServoOverTemperatureFault,
    ServoSilentFault,
    TelemetryForgedFault,
    _Fault,
    describe,
    start_time,
)

if TYPE_CHECKING:
    from companion.sim.world import SimWorld


@dataclass
class _Active:
    fault: ScheduledFault
    undo: Callable[[], None] | None
    during: Callable[[float], None] | None = None
    ticks_left: int | None = None  # controller_nan with duration 0: one arm tick


@dataclass
class FaultInjector:
    """Starts and ends the faults of ``schedule`` on ``world`` (and ``emulators``, --wire).

    ``event(kind, text)`` logs each start and end. ``applied`` lists what was injected,
    for the summary.
    """

    schedule: Sequence[_Fault]
    world: SimWorld
    emulators: Mapping[str, Any]
    event: Callable[[str, str], None]
    pending: list[tuple[int, _Fault]] = field(default_factory=list)
    active: list[_Active] = field(default_factory=list)
    applied: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.pending = list(enumerate(self.schedule))

    # ------------------------------------------------------------------ ticking
    def tick(self, t: float, phase_starts: Mapping[str, float]) -> None:
        """Start what is due, run what is in motion, undo what has ended (t [s])."""
        for index, spec in list(self.pending):
            start = start_time(spec, phase_starts)
            if start is not None and t >= start:
                self.pending.remove((index, spec))
                self._start(ScheduledFault(index, spec, t), t)
        for a in list(self.active):
            if a.during is not None:
                a.during(t)
            if a.ticks_left is None and t >= a.fault.end_s:
                self._end(a, t)

    def _start(self, f: ScheduledFault, t: float) -> None:
        undo, during = self._apply(f.spec, t)
        ticks = 1 if isinstance(f.spec, ControllerNanFault) and f.spec.duration_s == 0.0 else None
        self.active.append(_Active(f, undo, during, ticks))
        self.applied.append({"kind": f.kind, "t_s": t, "duration_s": _json_duration(f.spec.duration()),
                             "text": describe(f.spec)})
        self.event("fault_injected", f"{describe(f.spec)}")

    def _end(self, a: _Active, t: float) -> None:
        self.active.remove(a)
        if a.undo is not None:
            a.undo()
        self.event("fault_cleared", f"{a.fault.kind} ended")

    def _first(self, kind: type[_Fault]) -> _Active | None:
        return next((a for a in self.active if isinstance(a.fault.spec, kind)), None)

    def controller_nan(self) -> bool:
        """True while an injected controller NaN is active (one call for a one-tick fault)."""
        a = self._first(ControllerNanFault)
        if a is None:
            return False
        if a.ticks_left is not None:
            a.ticks_left -= 1
            if a.ticks_left <= 0:
                self._end(a, math.nan)
        return True

    def arm_period_factor(self) -> int:
        """How many periods each arm tick takes now (1: no overrun injected)."""
        a = self._first(ArmOverrunFault)
        return 1 if a is None else int(getattr(a.fault.spec, "period_factor", 1))

    def stall_end_s(self) -> float:
        """When an injected companion stall ends [s] (-inf: none is active)."""
        a = self._first(CompanionStallFault)
        return -math.inf if a is None else a.fault.end_s

    # ------------------------------------------------------------------ application
    def _apply(self, spec: _Fault, t: float) -> tuple[Callable[[], None] | None,
                                                      Callable[[float], None] | None]:
        """Start ``spec``; return (undo, per-tick action)."""
        w, emu = self.world, self.emulators
        vehicle, servos, sensor = emu.get("autopilot"), emu.get("joints"), emu.get("force_sensor")
        kind = getattr(spec, "kind", "")
        if kind == "link_loss":
            if vehicle is not None:
                vehicle.lose_link(math.inf)
                return lambda: vehicle.lose_link(0.0), None
            w.set_autopilot_link(up=False)
            return lambda: w.set_autopilot_link(up=True), None
        if kind == "telemetry_loss":
            if vehicle is not None:
                vehicle.stop_telemetry(math.inf)
                return lambda: vehicle.stop_telemetry(0.0), None
            w.set_autopilot_link(up=True, telemetry_up=False)
            return lambda: w.set_autopilot_link(up=True), None
        if isinstance(spec, PilotTakeoverFault):
            mode = FlightMode(spec.mode)
            if vehicle is not None:
                vehicle.pilot_takeover(mode)
            else:
                w.flight_controller.set_mode(mode)
            return None, None
        if isinstance(spec, BatteryLowFault):
            if vehicle is not None:
                before = vehicle.battery_v
                vehicle.battery_v = spec.voltage_v
                return lambda: setattr(vehicle, "battery_v", before), None
            before = w.battery_v
            w.set_battery_voltage(spec.voltage_v)
            return lambda: w.set_battery_voltage(before), None
        if isinstance(spec, ContactForceFault | PenetrationFault):
            return None, self._wall_motion(spec, t)
        if kind == "force_stale":
            if sensor is not None:
                sensor.streaming = False
                return lambda: setattr(sensor, "streaming", True), None
            w.freeze_force_sensor(math.inf)
            return lambda: w.freeze_force_sensor(0.0), None
        if kind == "force_nan":
            w.set_force_nan(True)
            return lambda: w.set_force_nan(False), None
        if isinstance(spec, ForceJumpFault):
            load = w.sensor_load
            w.set_sensor_load((load[0] + spec.jump_n, *load[1:]))
            return lambda: w.set_sensor_load(load), None
        if isinstance(spec, ServoSilentFault):
            j = spec.joint
            if servos is not None:
                servos.set_silent(j, True)
                return lambda: servos.set_silent(j, False), None
            w.drop_joint(j, True)
            return lambda: w.drop_joint(j, False), None
        if isinstance(spec, ServoErrorFault):
            j, code = spec.joint, spec.code
            if servos is not None:
                servos.inject_error(j, code)
                return lambda: servos.inject_error(j, 0), None
            w.set_servo_error(j, code)
            return lambda: w.set_servo_error(j, 0), None
        if isinstance(spec, ServoOverTemperatureFault):
            j = spec.joint
            if servos is not None:
                before = servos.temperature_c[j]
                servos.set_temperature(j, spec.temperature_c)
                return lambda: servos.set_temperature(j, before), None
            before = w.servo_temperature_c[j]
            w.set_servo_temperature(j, spec.temperature_c)
            return lambda: w.set_servo_temperature(j, before), None
        if isinstance(spec, ServoForgedFault):
            if servos is not None:
                return self._forge_servo(servos, spec)
            return self._forge_servo_in_process(spec)
        if isinstance(spec, CanFloodFault) and sensor is not None:
            return self._flood(sensor, spec)
        if isinstance(spec, ForceForgedFault):
            if sensor is not None:
                return self._forge_force(sensor, spec)
            return self._forge_force_in_process(spec)
        if isinstance(spec, TelemetryForgedFault):
            return self._forge_telemetry(spec)
        if isinstance(spec, GeofenceFault):
            force, torque = w.ext_force_world_n, w.ext_torque_body_nm
            w.set_external_wrench(tuple(force[i] + spec.force_n[i] for i in range(3)), torque)
            return lambda: w.set_external_wrench(force, torque), None
        return None, None  # controller_nan, arm_overrun, companion_stall: the app asks each tick

    @staticmethod
    def _forge_servo(servos: Any, spec: ServoForgedFault
                     ) -> tuple[Callable[[], None], Callable[[float], None]]:
        from companion.sim.can_devices import RogueCanParticipant

        rogue = RogueCanParticipant(servos.channel)
        joint = servos.joints[spec.joint]
        p_motor = joint.direction * (spec.position_rad - joint.zero_offset_rad)

        def forge(t: float) -> None:
            rogue.forge_servo_reply(joint, p_motor, temperature_c=spec.temperature_c,
                                    reply_id=servos.reply_id, count=spec.per_tick)

        return rogue.shutdown, forge

    @staticmethod
    def _flood(sensor: Any, spec: CanFloodFault) -> tuple[Callable[[], None], Callable[[float], None]]:
        from companion.sim.can_devices import RogueCanParticipant

        rogue = RogueCanParticipant(sensor.channel)
        ids = tuple(sensor.codec.data_index)

        def flood(_t: float) -> None:
            rogue.flood(spec.frames_per_tick, ids=ids)

        return rogue.shutdown, flood

    @staticmethod
    def _forge_force(sensor: Any, spec: ForceForgedFault
                     ) -> tuple[Callable[[], None], Callable[[float], None]]:
        from companion.sim.can_devices import RogueCanParticipant

        rogue = RogueCanParticipant(sensor.channel)
        force = spec.force_n

        def forge(_t: float) -> None:
            rogue.forge_force_reading(sensor.codec, force)

        return rogue.shutdown, forge

    def _forge_servo_in_process(self, spec: ServoForgedFault) -> tuple[Callable[[], None], None]:
        """``per_tick`` replies in joint ``joint``'s name with each reading, just before the
        servos' own (the in-process joints' gate judges them)."""
        from companion.sim.world import ForgedReply, JointMeasurement

        w = self.world
        reply: ForgedReply = (spec.joint, spec.position_rad, 0.0, 0.0, spec.temperature_c)
        replies = [reply] * spec.per_tick

        def forge(_m: JointMeasurement) -> list[ForgedReply]:
            return replies

        w.forge_joint_replies(forge)
        return lambda: w.forge_joint_replies(None), None

    def _forge_force_in_process(self, spec: ForceForgedFault) -> tuple[Callable[[], None], None]:
        """One reading of ``force_n`` (sensor frame, no torque) in the force sensor's name just
        before each genuine one (the in-process sensor's gate judges it)."""
        from companion.sim.world import ForceMeasurement

        w = self.world
        force = spec.force_n

        def forge(m: ForceMeasurement) -> ForceMeasurement:
            return ForceMeasurement(m.t_s, m.seq, force, (0.0, 0.0, 0.0))

        w.forge_force(forge)
        return lambda: w.forge_force(None), None

    def _forge_telemetry(self, spec: TelemetryForgedFault) -> tuple[Callable[[], None], None]:
        from companion.sim.world import PoseMeasurement

        w = self.world
        roll, offset = spec.roll_rad, spec.position_offset_m

        def forge(m: PoseMeasurement) -> PoseMeasurement:
            p, a = m.position_m, m.attitude_rad
            return PoseMeasurement(m.t_s, m.seq, (p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]),
                                   m.velocity_m_s, (roll, a[1], a[2]), m.body_rate_rad_s)

        w.forge_telemetry(forge)
        return lambda: w.forge_telemetry(None), None

    def _wall_motion(self, spec: ContactForceFault | PenetrationFault, t0: float) -> Callable[[float], None]:
        wall = self.world.plant.wall
        if wall is None:
            raise ValueError(f"{spec.kind}: the simulated world has no wall")
        x0 = wall.x_wall_m
        shift = -spec.surge_m if isinstance(spec, ContactForceFault) else spec.give_m

        def move(t: float) -> None:
            self.world.move_wall(x0 + shift * quintic_blend(t, t0, spec.duration_s)[0])

        move(t0)
        return move


def _json_duration(value: float) -> float | None:
    return None if math.isinf(value) else value
