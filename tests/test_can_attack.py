"""A rogue participant on the CAN bus (its own python-can Bus on the virtual channel)
against the servo and force-sensor drivers and their emulators: forged joint positions,
forged temperatures, a random-frame flood on the force sensor. Each must be counted, not
believed, and a run of them must become the supervisor's ``joint_implausible`` /
``force_implausible`` fault; the real device's samples go on being used.

Stepped in lockstep on a test clock (1 kHz ticks): every frame is real, the run is
deterministic.
"""

from __future__ import annotations

import asyncio
import math
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import pytest

from companion.drivers.base import FlightMode, JointTorqueCommand
from companion.drivers.can.bus import CanBusConfig
from companion.drivers.can.force_sensor import CanForceSensor
from companion.drivers.can.mit_codec import AK80_9, MitJointConfig
from companion.drivers.can.servos import CanJointActuators
from companion.profiles.app_profile import SafetyCfg
from companion.safety.supervisor import Fault, HealthSample, SafetySupervisor
from companion.sim.can_devices import ForceSensorEmulator, MitServoEmulator, RogueCanParticipant

REPO = Path(__file__).resolve().parents[1]
RFT_DBC = REPO / "config" / "can" / "robotous_rft.dbc"
JOINTS = tuple(MitJointConfig(can_id=0x11 + i, limits=AK80_9) for i in range(3))
Q_REAL = [0.3, 0.8, -0.5]  # rad


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Arm:
    """JointPort: joints at rest where the test puts them; torques recorded."""

    def __init__(self) -> None:
        self.q = list(Q_REAL)
        self.tau = [0.0, 0.0, 0.0]

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        return tuple(self.q), (0.0, 0.0, 0.0), tuple(self.tau)

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        self.tau = [float(t) for t in torques]


class Wrench:
    def __init__(self, fx: float) -> None:
        self.fx = fx

    def contact_wrench(self) -> Sequence[float]:
        return (self.fx, 0.1, -0.2, 0.01, 0.0, 0.0)


class Rig:
    """Servos, force sensor, their drivers and a rogue on one virtual channel."""

    def __init__(self, fx: float = 2.0) -> None:
        self.channel = f"test-can-attack-{uuid.uuid4().hex[:8]}"
        self.clock = Clock()
        self.arm = Arm()
        self.wrench = Wrench(fx)
        self.emu_bus = can.Bus(interface="virtual", channel=self.channel)
        self.servos = MitServoEmulator(self.emu_bus, JOINTS, self.arm, clock=self.clock, temperature_c=40.0)
        self.sensor_bus = can.Bus(interface="virtual", channel=self.channel)
        self.sensor = ForceSensorEmulator(self.sensor_bus, self.wrench, RFT_DBC, rate_hz=1000.0,
                                          clock=self.clock)
        self.rogue = RogueCanParticipant(self.channel, seed=7)
        bus = CanBusConfig("virtual", self.channel, polled=True)
        self.joints = CanJointActuators(bus, JOINTS, "devices.joints", clock=self.clock)
        self.force = CanForceSensor(bus, RFT_DBC, "devices.force_sensor", rate_hz=1000.0, clock=self.clock)
        self.supervisor = SafetySupervisor(SafetyCfg(), [80.0] * 3)
        self.reactions: list = []

    async def start(self) -> None:
        await self.joints.open()
        await self.force.open()
        stop = asyncio.Event()

        async def service() -> None:
            while not stop.is_set():
                self.servos.service(self.clock.t)
                await asyncio.sleep(0.0005)

        task = asyncio.create_task(service())
        try:
            await self.joints.enable()
        finally:
            stop.set()
            await task
        for _ in range(20):
            self.tick()

    def tick(self) -> None:
        """One 1 ms arm tick: commands out, the devices answer, the drivers read, the
        supervisor checks (with the values the app passes in HealthSample)."""
        t = self.clock.t
        self.joints.send_torques(JointTorqueCommand(t, (0.5, -0.5, 0.2)))
        self.servos.service(t)
        self.sensor.service(t)
        js = self.joints.latest()
        fs = self.force.latest()
        assert js is not None
        h = HealthSample(
            t_s=t, link_ok=True, telemetry_seq=None, armed=True, mode=FlightMode.OFFBOARD,
            commanding_platform=True, battery_v=16.0, position_m=None,
            force_seq=None if fs is None else fs.seq, force_n=math.nan if fs is None else fs.force_n[0],
            arm_active=True,
            joint_reply_age_s=tuple(self.joints.reply_age_s(i) for i in range(3)),
            joint_error_code=js.error_code, joint_temperature_c=js.temperature_c,
            arm_missed_periods=0,
            joint_implausible=self.joints.health().implausible,
            force_implausible=self.force.health().implausible,
        )
        self.reactions += self.supervisor.check(h)
        self.clock.t = t + 0.001

    def faults(self) -> list[Fault]:
        return [r.fault for r in self.reactions]

    async def close(self) -> None:
        for _ in range(60):  # a rogue has left: a contested joint's replies are believed again
            self.tick()
        await self.force.close()
        stop = asyncio.Event()

        async def service() -> None:  # the servos confirm the EXIT frames on the running clock
            while not stop.is_set():
                self.servos.service(self.clock.t)
                self.clock.t += 0.0005
                await asyncio.sleep(0.0005)

        task = asyncio.create_task(service())
        try:
            await self.joints.close()
        finally:
            stop.set()
            await task
        assert self.joints.shutdown_problems == ()
        self.rogue.shutdown()
        self.emu_bus.shutdown()
        self.sensor_bus.shutdown()


def run(coro: object) -> None:
    asyncio.run(asyncio.wait_for(coro, timeout=60))  # type: ignore[arg-type]


def test_forged_joint_positions_are_counted_not_believed() -> None:
    """Joint 1 is really at 0.8 rad; for 0.5 s a rogue answers every command with "joint 1 at
    0 rad" (the attack that crashed the vehicle, there for 2 s). The driver never reports
    0 rad; two replies to one command prove a second sender, so from the second one on
    neither is believed (nothing tells which is the servo's). The supervisor raises
    joint_implausible at once, and the servo fault (joint 1 silent: torque off on it) once
    nothing was believed for servo_silent_s."""

    async def main() -> None:
        rig = Rig()
        rig.sensor.streaming = True
        await rig.start()
        forged = 0
        for _ in range(500):
            forged += rig.rogue.forge_servo_reply(JOINTS[1], position_rad=0.0, torque_nm=-0.5)
            rig.tick()
            s = rig.joints.latest()
            assert s is not None
            assert s.position_rad[1] == pytest.approx(0.8, abs=1e-3)
        # each tick the forged reply and the servo's own: neither believed
        assert rig.joints.implausible_counts[1] == 2 * forged == 1000
        assert rig.joints.implausible_counts[0] == rig.joints.implausible_counts[2] == 0
        assert rig.joints.health().error_counts["excess_reply"] >= forged - 1
        assert rig.joints.health().implausible == 2 * forged
        first = next(r for r in rig.reactions if r.fault is Fault.JOINT_IMPLAUSIBLE)
        assert first.t_s < 0.03 + 0.01  # within a few forged replies of the start (0.02 s)
        servo = [r for r in rig.reactions if r.fault is Fault.SERVO]
        assert len(servo) == 1 and servo[0].joint == 1 and "silent" in servo[0].reason, servo
        assert 0.02 + 0.015 <= servo[0].t_s <= 0.02 + 0.025, servo  # servo_silent_s after the start
        await rig.close()

    run(main())


def test_forged_fast_ramp_is_counted() -> None:
    """A subtler forgery: replies that move joint 0 away at 200 rad/s (four times what an
    AK80-9 can encode): each one is a jump the joint cannot make."""

    async def main() -> None:
        rig = Rig()
        await rig.start()
        for k in range(100):
            rig.rogue.forge_servo_reply(JOINTS[0], position_rad=0.3 + 0.2 * (k + 1), torque_nm=0.5)
            rig.tick()
            s = rig.joints.latest()
            assert s is not None and s.position_rad[0] == pytest.approx(0.3, abs=1e-3)
        assert rig.joints.implausible_counts[0] >= 95
        assert Fault.JOINT_IMPLAUSIBLE in rig.faults()
        await rig.close()

    run(main())


def test_one_forged_temperature_is_counted_and_switches_nothing_off() -> None:
    """One forged reply with 120 °C (position copied from the real joint) among 40 °C
    replies: never believed, counted once, no servo fault, no implausible fault (one
    sample is not a run)."""

    async def main() -> None:
        rig = Rig()
        await rig.start()
        rig.rogue.forge_servo_reply(JOINTS[2], position_rad=Q_REAL[2], torque_nm=0.2, temperature_c=120.0)
        for _ in range(100):
            rig.tick()
            s = rig.joints.latest()
            assert s is not None and s.temperature_c[2] == 40.0
        assert rig.joints.health().error_counts["implausible"] == 1
        assert rig.faults() == []
        await rig.close()

    run(main())


def test_forged_temperature_stream_is_a_fault_not_an_over_temperature() -> None:
    async def main() -> None:
        rig = Rig()
        await rig.start()
        for _ in range(150):
            rig.rogue.forge_servo_reply(JOINTS[2], position_rad=Q_REAL[2], torque_nm=0.2, temperature_c=120.0)
            rig.tick()
            s = rig.joints.latest()
            assert s is not None and s.temperature_c[2] == 40.0
        assert rig.joints.implausible_counts[2] >= 149
        assert Fault.JOINT_IMPLAUSIBLE in rig.faults()
        # never an over-temperature: the joint is contested, then silent (torque off on it)
        servo = [r for r in rig.reactions if r.fault is Fault.SERVO]
        assert [(r.joint, "silent" in r.reason) for r in servo] == [(2, True)], servo
        await rig.close()

    run(main())


def test_a_real_temperature_step_is_still_believed() -> None:
    """The servo itself reports 95 °C from now on (every reply): believed after the
    confirmation time (20 ms), and then the servo fault, as before."""

    async def main() -> None:
        rig = Rig()
        await rig.start()
        rig.servos.set_temperature(1, 95.0)
        seen = []
        for _ in range(100):
            rig.tick()
            s = rig.joints.latest()
            assert s is not None
            seen.append(s.temperature_c[1])
        assert seen[0] == 40.0 and seen[-1] == 95.0
        assert 18 <= seen.index(95.0) <= 25
        assert rig.joints.health().error_counts.get("implausible", 0) == 0
        assert rig.faults() == [Fault.SERVO]
        await rig.close()

    run(main())


def test_random_frame_flood_is_no_force_reading() -> None:
    """The sensor really reads 2.0 N. A rogue floods random frames (random length 0..8) on
    the sensor's IDs 0x001/0x002 and on random IDs, 10 frames per 1 ms tick, for 0.5 s: the
    reading never leaves 2.0 N (no false 7.4 N), the junk is counted and the supervisor
    raises force_implausible and stops using the force."""

    async def main() -> None:
        rig = Rig(fx=2.0)
        rig.sensor.streaming = True
        await rig.start()
        worst = 0.0
        for _ in range(500):
            rig.rogue.flood(6, ids=(0x001, 0x002))
            rig.rogue.flood(4)
            rig.tick()
            fs = rig.force.latest()
            assert fs is not None
            worst = max(worst, abs(fs.force_n[0] - 2.0), abs(fs.force_n[1] - 0.1), abs(fs.force_n[2] + 0.2))
        assert worst <= 0.02  # one count
        health = rig.force.health()
        assert health.implausible > 500
        assert health.samples > 100  # the sensor's own readings still get through
        faults = [r for r in rig.reactions if r.fault is Fault.FORCE_IMPLAUSIBLE]
        assert len(faults) == 1 and faults[0].force_valid is False
        await rig.close()

    run(main())


def test_forged_force_readings_faster_than_the_sensor_are_not_used() -> None:
    """Well-formed readings with a plausible value (2.3 N) right after each real one: the
    sensor sends every 1 ms, these come sooner: not used, counted, a fault."""

    async def main() -> None:
        rig = Rig(fx=2.0)
        rig.sensor.streaming = True
        await rig.start()
        for _ in range(300):
            rig.sensor.service(rig.clock.t)
            rig.rogue.forge_force_reading(rig.force.codec, (2.3, 0.1, -0.2), (0.01, 0.0, 0.0))
            rig.tick()
            fs = rig.force.latest()
            assert fs is not None and fs.force_n[0] == pytest.approx(2.0, abs=0.02)
        assert rig.force.health().error_counts["implausible"] >= 290
        assert Fault.FORCE_IMPLAUSIBLE in rig.faults()
        await rig.close()

    run(main())


def test_force_step_faster_than_the_sensor_can_change_is_not_used() -> None:
    """A forged reading replacing a real one (same timing, value 40 N above): a step the
    sensor's output cannot make in 1 ms; real steps of a few newtons still pass."""

    async def main() -> None:
        rig = Rig(fx=2.0)
        rig.sensor.streaming = True
        await rig.start()
        rig.sensor.streaming = False
        rig.clock.t += 0.001
        rig.rogue.forge_force_reading(rig.force.codec, (42.0, 0.1, -0.2), (0.01, 0.0, 0.0))
        rig.tick()
        fs = rig.force.latest()
        assert fs is not None and fs.force_n[0] == pytest.approx(2.0, abs=0.02)
        assert rig.force.health().error_counts["implausible"] == 1
        rig.sensor.streaming = True
        rig.wrench.fx = 7.0  # a real 5 N step within 1 ms (contact): believed
        for _ in range(3):
            rig.tick()
        fs = rig.force.latest()
        assert fs is not None and fs.force_n[0] == pytest.approx(7.0, abs=0.02)
        assert rig.force.health().error_counts["implausible"] == 1
        await rig.close()

    run(main())


def test_wire_fault_kinds_put_a_rogue_on_the_bus() -> None:
    """``servo_forged`` and ``can_flood`` (``--fault``, ``--wire`` only) act through a real
    rogue participant on the emulators' channel, for the time they last."""
    from pydantic import TypeAdapter

    from companion.safety.faults import InjectedFault, validate_fault_args
    from companion.safety.injection import FaultInjector

    adapter: TypeAdapter[object] = TypeAdapter(InjectedFault)
    specs = [adapter.validate_python(e) for e in validate_fault_args(
        ["servo_forged@0.05:0.15,joint=1,position_rad=0.0,per_tick=2",
         "can_flood@0.05:0.15,frames_per_tick=8"])]

    async def main() -> None:
        rig = Rig(fx=2.0)
        await rig.start()
        events: list[tuple[str, str]] = []
        emulators = {"joints": rig.servos, "force_sensor": rig.sensor}
        injector = FaultInjector(specs, world=None, emulators=emulators,  # type: ignore[arg-type]
                                 event=lambda kind, text: events.append((kind, text)))
        for _ in range(250):
            injector.tick(rig.clock.t, {})
            rig.tick()
            js, fs = rig.joints.latest(), rig.force.latest()
            assert js is not None and js.position_rad[1] == pytest.approx(0.8, abs=1e-3)
            assert fs is not None and fs.force_n[0] == pytest.approx(2.0, abs=0.02)
        kinds = [k for k, _ in events]
        assert kinds == ["fault_injected", "fault_injected", "fault_cleared", "fault_cleared"]
        assert rig.joints.implausible_counts[1] >= 2 * 140
        assert rig.force.health().implausible > 50
        assert {Fault.JOINT_IMPLAUSIBLE, Fault.FORCE_IMPLAUSIBLE} <= set(rig.faults())
        before = (rig.joints.health().implausible, rig.force.health().implausible)
        for _ in range(50):  # the rogue has left the bus
            rig.tick()
        assert (rig.joints.health().implausible, rig.force.health().implausible) == before
        await rig.close()

    run(main())


def test_forged_force_stream_ahead_of_the_sensor_is_a_fault() -> None:
    """``force_forged`` (``--wire`` only): a well-formed reading of 0 N in the sensor's name on
    every tick, sent just before the sensor's own 2 N. Nothing on the frames tells the two
    apart: the driver believes whichever comes first in a period (here the forged one; a
    0 -> 2 N step is one a real contact makes) and refuses the other as too soon, so every
    period one reading is refused and counted. The supervisor's ``force_implausible`` fires
    within its run (5 in 0.1 s) and declares the force invalid: the arm no longer uses it."""
    from pydantic import TypeAdapter

    from companion.safety.faults import InjectedFault, validate_fault_args
    from companion.safety.injection import FaultInjector

    spec = TypeAdapter(InjectedFault).validate_python(
        validate_fault_args(["force_forged@0.05:0.2,force_n=[0.0, 0.0, 0.0]"])[0])

    async def main() -> None:
        rig = Rig(fx=2.0)
        rig.sensor.streaming = True
        await rig.start()
        events: list[tuple[str, str]] = []
        injector = FaultInjector([spec], world=None,
                                 emulators={"joints": rig.servos, "force_sensor": rig.sensor},
                                 event=lambda kind, text: events.append((kind, text)))
        for _ in range(300):
            injector.tick(rig.clock.t, {})
            rig.tick()
        assert [k for k, _ in events] == ["fault_injected", "fault_cleared"]
        assert rig.force.health().error_counts["implausible"] >= 190, rig.force.health().error_counts
        first = next(r for r in rig.reactions if r.fault is Fault.FORCE_IMPLAUSIBLE)
        assert 0.05 <= first.t_s <= 0.05 + 0.006 and first.force_valid is False, first
        fs = rig.force.latest()  # the rogue has left: the sensor's own readings again
        assert fs is not None and fs.force_n[0] == pytest.approx(2.0, abs=0.02)
        await rig.close()

    run(main())


def test_wire_fault_kinds_are_refused_in_process() -> None:
    from pydantic import TypeAdapter

    from companion.profiles.profile import ProfileError
    from companion.safety.faults import InjectedFault, check_schedule

    spec = TypeAdapter(InjectedFault).validate_python({"kind": "can_flood", "at_s": 1.0})
    with pytest.raises(ProfileError, match=r"faults.0 \(can_flood\): acts on the CAN bus; run it with"):
        check_schedule([spec], ["contact"], wire=False)
    check_schedule([spec], ["contact"], wire=True)


def _health(t: float, joint_implausible: int, force_implausible: int = 0) -> HealthSample:
    return HealthSample(
        t_s=t, link_ok=True, telemetry_seq=None, armed=True, mode=FlightMode.OFFBOARD,
        commanding_platform=True, battery_v=16.0, position_m=None, force_seq=None, force_n=math.nan,
        arm_active=False, joint_reply_age_s=(0.0,) * 3, joint_error_code=(0,) * 3,
        joint_temperature_c=(40.0,) * 3, arm_missed_periods=0,
        joint_implausible=joint_implausible, force_implausible=force_implausible)


def test_the_supervisor_needs_a_run_not_a_sample() -> None:
    """Defaults: 5 within 0.1 s. One implausible sample every 30 ms (33/s) for 3 s drains
    away and is no fault; a burst of 5 is."""
    cfg = SafetyCfg()
    assert (cfg.implausible_count, cfg.implausible_window_s) == (5, 0.1)
    sup = SafetySupervisor(cfg, [80.0] * 3)
    count, reactions = 0, []
    for k in range(3000):
        t = k * 0.001
        if k % 30 == 0:
            count += 1
        reactions += sup.check(_health(t, count))
    assert reactions == [] and count == 100
    reactions += sup.check(_health(3.0, count + 5))
    assert [r.fault for r in reactions] == [Fault.JOINT_IMPLAUSIBLE]
    assert "servo replies not believed: 105 so far" in reactions[0].reason
    assert reactions[0].force_valid is True
    force = sup.check(_health(3.001, count + 5, force_implausible=5))
    assert [r.fault for r in force] == [Fault.FORCE_IMPLAUSIBLE] and force[0].force_valid is False
    assert force[0].describe() == "force to zero, retract; then land"


ATTACK_AFTER_CONTACT_S = 1.5  # into the contact phase (the 3 N hold of the fault-matrix mission) [s]
ATTACK_S = 2.0  # [s of simulated time]


def fly_wire_with_a_rogue(out_dir: Path, fault: str, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The app with ``--wire`` (config/app/sim-wire.yaml, the fault-matrix mission) and
    ``--fault FAULT``: a rogue participant on the emulators' CAN channel, stepped with the
    world (``per_tick`` / ``frames_per_tick`` per 1 kHz physics step of simulated time: the
    attack's strength does not depend on the machine's speed). Returns the simulated truth
    (max |roll|, |pitch| and contact force from the attack's start to the end of the
    flight), the drivers' counts, the summary and the log's events."""
    from companion.flightlog.recorder import read_log
    from companion.mission.phases import load_mission
    from companion.profiles.app_profile import load_app_profile
    from companion.profiles.profile import CONFIG_DIR
    from companion.runtime.app import App, AppOptions
    from companion.runtime.scheduler import new_event_loop
    from companion.safety.faults import validate_fault_args

    profile = load_app_profile(CONFIG_DIR / "app" / "sim-wire.yaml", list(overrides),
                               validate_fault_args([fault]))
    app = App(profile, load_mission("fault-matrix"), AppOptions(wire=True, out_dir=out_dir, status=False))
    world, joints, force = app.devices.world, app.devices.joints, app.devices.force_sensor
    assert world is not None and isinstance(joints, CanJointActuators) and isinstance(force, CanForceSensor)
    seen: dict[str, Any] = {"pitch": 0.0, "roll": 0.0, "force": 0.0, "start_s": None}

    def watch(t: float) -> None:
        contact = app.runner.phase_started_s.get("contact")
        if contact is None or t < contact + ATTACK_AFTER_CONTACT_S:
            return
        if seen["start_s"] is None:
            seen["start_s"] = t
            seen["q1_true"] = float(world.plant.q[1])
        plant = world.plant
        seen["pitch"] = max(seen["pitch"], abs(float(plant.attitude_rad[1])))
        seen["roll"] = max(seen["roll"], abs(float(plant.attitude_rad[0])))
        seen["force"] = max(seen["force"], float(plant.contact_force_n))

    app.after_physics_tick.append(watch)
    loop = new_event_loop()
    try:
        summary = loop.run_until_complete(app.run())
    finally:
        loop.close()
    events = read_log(out_dir / "flight.mcap").get("/events", {})
    return {**seen, "joint_implausible": joints.implausible_counts,
            "force_implausible": force.health().implausible,
            "force_errors": dict(force.health().error_counts), "summary": summary,
            "events": list(zip((str(k) for k in events.get("kind", [])),
                               (str(x) for x in events.get("text", [])), strict=True))}


def _check_wire_attack(r: dict[str, Any], fault: str) -> None:
    summary = r["summary"]
    print({k: v for k, v in r.items() if k not in ("summary", "events")},
          {k: summary[k] for k in ("mission_complete", "aborted_reason", "force_peak_n", "realtime_factor")},
          summary["reactions"], summary["faults_injected"])
    assert r["start_s"] is not None, f"the flight ended before the attack: {summary['aborted_reason']}"
    injected = summary["faults_injected"]
    assert len(injected) == 1 and abs(injected[0]["t_s"] - r["start_s"]) <= 0.002, (injected, r["start_s"])
    # the simulated truth: no flip, no blow on the wall
    assert r["pitch"] <= 0.6 and r["roll"] <= 0.6 and r["force"] <= 20.0, r
    assert summary["reactions"], f"nothing reacted to the attack ({fault} expected)"
    first = summary["reactions"][0]
    assert first["fault"] == fault, summary["reactions"]
    assert 0.0 <= first["t_s"] - r["start_s"] < 0.05, (first, r["start_s"])  # within a few forged frames
    assert first["reaction"].startswith("force to zero, retract"), first
    kinds = [k for k, _ in r["events"]]
    assert "fault_injected" in kinds and "reaction" in kinds, r["events"]
    assert any(fault in x for k, x in r["events"] if k in ("fault", "reaction")), r["events"]


@pytest.mark.attack
def test_forged_joint_replies_during_the_contact_of_a_wire_flight(tmp_path: Path) -> None:
    """Issue 13's attack on the servos, in a ``--wire`` flight: 1.5 s into the contact, for
    2 s, a rogue answers in joint 1's name "at 0 rad" on every 1 kHz physics step (the
    attack that put 2.2 kN on the wall and flipped the vehicle). The driver refuses them,
    the supervisor's ``joint_implausible`` fires at once and the arm retracts; the vehicle
    never flips (|pitch| <= 0.6 rad in the simulated truth), the tool never above 20 N."""
    when = f"contact+{ATTACK_AFTER_CONTACT_S}:{ATTACK_S}"
    r = fly_wire_with_a_rogue(tmp_path, f"servo_forged@{when},joint=1,position_rad=0.0,per_tick=1")
    _check_wire_attack(r, "joint_implausible")
    assert abs(r["q1_true"]) > 0.3, r["q1_true"]  # the forged 0 rad is far from the real joint
    assert r["joint_implausible"][1] >= 100 and r["joint_implausible"][0] == r["joint_implausible"][2] == 0, r


@pytest.mark.attack
def test_random_frame_flood_on_the_force_sensor_during_the_contact_of_a_wire_flight(tmp_path: Path) -> None:
    """A rogue floods the force sensor's frame IDs with random frames (10 per 1 kHz physics
    step) 1.5 s into the contact, for 2 s: no false reading is used (``force_implausible``,
    the force no longer believed: force to zero, retract), no flip, never above 20 N."""
    when = f"contact+{ATTACK_AFTER_CONTACT_S}:{ATTACK_S}"
    r = fly_wire_with_a_rogue(tmp_path, f"can_flood@{when},frames_per_tick=10")
    _check_wire_attack(r, "force_implausible")
    assert r["force_implausible"] >= 100, r


@pytest.mark.attack
def test_forged_force_stream_during_the_contact_of_a_wire_flight(tmp_path: Path) -> None:
    """A rogue sends well-formed readings of 0 N in the force sensor's name, one per 1 kHz
    physics step just before the sensor's own, 1.5 s into the 3 N hold, for 2 s: the
    impedance loop, believing them, would press harder. The sensor's own readings come
    too soon after the forged ones and are refused, counted: ``force_implausible`` (the
    force no longer used: force to zero, retract); no flip, never above 20 N."""
    when = f"contact+{ATTACK_AFTER_CONTACT_S}:{ATTACK_S}"
    r = fly_wire_with_a_rogue(tmp_path, f"force_forged@{when},force_n=[0.0, 0.0, 0.0]")
    _check_wire_attack(r, "force_implausible")
    assert r["force_implausible"] >= 100, r
