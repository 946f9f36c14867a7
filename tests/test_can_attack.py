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
    0 rad" (the attack that crashed the vehicle, there for 2 s). The driver never reports 0 rad, keeps the
    real replies and the supervisor raises joint_implausible (not a servo fault: the real
    servo still answers)."""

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
        assert rig.joints.implausible_counts[1] == forged == 500
        assert rig.joints.implausible_counts[0] == rig.joints.implausible_counts[2] == 0
        assert rig.joints.health().implausible == forged
        assert Fault.JOINT_IMPLAUSIBLE in rig.faults()
        assert Fault.SERVO not in rig.faults()
        first = next(r for r in rig.reactions if r.fault is Fault.JOINT_IMPLAUSIBLE)
        assert first.t_s < 0.03 + 0.01  # within a few forged replies of the start (0.02 s)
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
        assert Fault.SERVO not in rig.faults()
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
