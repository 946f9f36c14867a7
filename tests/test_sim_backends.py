"""The in-process sim backends (companion.sim.backends) on a shared SimWorld.

Closed loop through the driver protocols only (the test owns the clock and calls
``world.step``): take off with the simulated autopilot, hold, hold the arm against gravity
with torques computed here from ``companion.sim.arm.gravity_torque``, press on the wall and
read the force sensor. Plus both output modes, health/staleness under the world's fault
hooks, the servo timeout, lifecycle idempotence and the world's emulator ports.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import can
import numpy as np
import pytest

from companion.drivers.base import (
    AttitudeSetpoint,
    Autopilot,
    CommandRejectedError,
    CommandTimeoutError,
    DeviceNotOpenError,
    FlightMode,
    ForceSensor,
    JointActuators,
    JointTorqueCommand,
    ThrustTorqueSetpoint,
)
from companion.drivers.can.mit_codec import (
    AK80_9,
    ENTER_MOTOR_MODE,
    MitJointConfig,
    encode_command,
)
from companion.sim.arm import ArmParams, gravity_torque
from companion.sim.backends import SimAutopilot, SimForceSensor, SimJointActuators
from companion.sim.can_devices import JointPort, MitServoEmulator, WrenchPort
from companion.sim.contact import WallContact
from companion.sim.flight_controller import PlatformPlantPort
from companion.sim.sensors import ForceSensorModel
from companion.sim.vehicle_emulator import VehicleEmulator
from companion.sim.world import SimWorld

DT = 0.002  # physics and control step [s]
ARM = ArmParams()
Q_CONTACT = (0.46, 0.79, 0.31)  # tool horizontal at x = 0.748 m, z = -0.307 m (arm base)
KP, KD = 3.0, 0.2  # joint PD [N m/rad, N m s/rad]; kd well below the 2 I_eff / dt limit

async def step_until(world: SimWorld, pred: Callable[[], bool], timeout_s: float,
                     each: Callable[[], None] | None = None) -> float:
    """Step the world (after ``each``, the control cycle) until ``pred``; sim time taken."""
    t0 = world.t_s
    while not pred():
        if world.t_s - t0 > timeout_s:
            raise AssertionError(f"not reached within {timeout_s} s of sim time")
        if each is not None:
            each()
        world.step(DT)
    return world.t_s - t0


async def step_while(world: SimWorld, task: asyncio.Future[None]) -> None:
    """Be the clock while an awaitable (e.g. tare) waits for samples."""
    while not task.done():
        world.step(DT)
        await asyncio.sleep(0)
    task.result()


class ArmHold:
    """The test's joint controller: gravity compensation + PD to a ramped reference."""

    def __init__(self, joints: SimJointActuators) -> None:
        self.joints = joints
        self.q_from = np.zeros(3)
        self.q_to = np.zeros(3)
        self.t0 = 0.0
        self.ramp_s = 1.0

    def move(self, q_to: tuple[float, float, float], t_now: float, ramp_s: float) -> None:
        s = self.joints.latest()
        assert s is not None
        self.q_from = np.array(s.position_rad)
        self.q_to = np.array(q_to)
        self.t0, self.ramp_s = t_now, ramp_s

    def __call__(self) -> None:
        s = self.joints.latest()
        assert s is not None
        q, qd = np.array(s.position_rad), np.array(s.velocity_rad_s)
        a = min(1.0, (s.stamp_s - self.t0) / self.ramp_s)
        q_ref = self.q_from + a * (self.q_to - self.q_from)
        tau = gravity_torque(ARM, q) + KP * (q_ref - q) - KD * qd
        self.joints.send_torques(JointTorqueCommand(s.stamp_s, tuple(float(t) for t in tau)))


def test_closed_loop_takeoff_hold_arm_and_press_wall() -> None:
    wall_x = 0.70  # the tool at Q_CONTACT would be at 0.748 m: 4.8 cm beyond the wall
    world = SimWorld(
        arm=ARM,
        wall=WallContact(wall_x, stiffness_n_m=3000.0, damping_n_s_m=20.0),
        fc_params=SimWorld.default_fc_params(None, ARM, pos_wn_rad_s=(3.0, 3.0)),
        force_model=ForceSensorModel(bias_n=0.8, resolution_n=0.01),
    )
    ap, joints, force = SimAutopilot(world), SimJointActuators(world), SimForceSensor(world)

    async def scenario() -> None:
        async with ap, joints, force:
            assert isinstance(ap, Autopilot) and isinstance(joints, JointActuators)
            assert isinstance(force, ForceSensor)
            await ap.set_mode(FlightMode.HOLD)
            await ap.arm()
            await ap.takeoff(1.0)
            await joints.enable()
            hold = ArmHold(joints)

            def state_z() -> float:
                s = ap.latest_state()
                assert s is not None
                return s.position_m[2]

            await step_until(world, lambda: abs(state_z() - 1.0) < 0.05
                             and ap.status().mode is FlightMode.HOLD, 6.0, hold)
            await step_until(world, lambda: world.t_s >= 5.0, 6.0, hold)
            # Hovering at 1 m with the arm hanging, held by the gravity-compensating loop.
            s = ap.latest_state()
            assert s is not None and abs(s.position_m[2] - 1.0) < 0.05
            assert max(abs(v) for v in s.velocity_m_s) < 0.05
            # Tare off the sensor bias (the clock keeps running during tare).
            f0 = force.latest()
            assert f0 is not None and f0.force_n[0] == pytest.approx(0.8, abs=0.01)
            await step_while(world, asyncio.ensure_future(force.tare(20)))
            f1 = force.latest()
            assert f1 is not None and abs(f1.force_n[0]) < 0.011
            # Reach out to the contact pose: the arm must hold itself against gravity.
            hold.move(Q_CONTACT, world.t_s, 2.0)
            t_move = world.t_s
            await step_until(world, lambda: world.t_s - t_move > 3.0, 4.0, hold)
            js = joints.latest()
            assert js is not None
            tool_x = float(world.plant.ee_position_world()[0])
            assert tool_x > wall_x  # in contact
            contact = force.latest()
            assert contact is not None and contact.force_n[0] > 0.3
            assert contact.force_n[0] == pytest.approx(world.plant.contact_force_n, abs=0.02)
            # The platform holds its altitude and attitude while the arm presses.
            s = ap.latest_state()
            assert s is not None and abs(s.position_m[2] - 1.0) < 0.1
            assert abs(s.attitude_rad[0]) < 0.05 and abs(s.attitude_rad[1]) < 0.2
            # Retract: the contact ends and the (tared) sensor reads zero again.
            hold.move((0.2, 0.4, 0.2), world.t_s, 1.0)
            t_back = world.t_s
            await step_until(world, lambda: world.t_s - t_back > 2.0, 3.0, hold)
            assert float(world.plant.ee_position_world()[0]) < wall_x
            js = joints.latest()
            assert js is not None  # held against gravity (PD alone would sag ~0.5 rad)
            assert js.position_rad == pytest.approx((0.2, 0.4, 0.2), abs=0.03)
            assert max(abs(v) for v in js.velocity_rad_s) < 0.2
            released = force.latest()
            assert released is not None and abs(released.force_n[0]) < 0.011
            h = joints.health()
            assert h.connected and h.errors == 0, dict(h.error_counts)
            assert force.health().connected and ap.health().connected

    asyncio.run(scenario())


def test_attitude_mode_pitch_accelerates_forward() -> None:
    """OFFBOARD ``attitude`` mode through the inner loop: +pitch tilts thrust to +x."""
    world = SimWorld(fc_params=SimWorld.default_fc_params(auto_disarm_s=0.5))
    ap = SimAutopilot(world)

    async def scenario() -> None:
        async with ap:
            w = world.weight_n

            def send(pitch: float, thrust: float) -> Callable[[], None]:
                return lambda: ap.send_attitude_target(
                    AttitudeSetpoint(world.t_s, thrust, (0.0, pitch, 0.0)))

            with pytest.raises(CommandRejectedError):
                await ap.set_mode(FlightMode.OFFBOARD)  # no setpoint stream yet
            await step_until(world, lambda: world.t_s > 0.3, 1.0, send(0.0, 0.0))
            await ap.set_mode(FlightMode.OFFBOARD)
            await ap.arm()
            await step_until(world, lambda: world.plant.position_m[2] > 0.5, 3.0, send(0.0, 1.2 * w))
            await step_until(world, lambda: world.t_s > 2.5, 3.0, send(0.1, w / math.cos(0.1)))
            s = ap.latest_state()
            assert s is not None
            assert s.attitude_rad[1] == pytest.approx(0.1, abs=0.01)
            assert s.velocity_m_s[0] > 0.3
            await ap.land()
            await step_until(world, lambda: not ap.status().armed, 10.0)

    asyncio.run(scenario())


def test_thrust_torque_mode_passes_u_through() -> None:
    world = SimWorld()
    ap = SimAutopilot(world)

    async def scenario() -> None:
        async with ap:
            w = world.weight_n

            def send(thrust: float, roll_torque: float) -> Callable[[], None]:
                return lambda: ap.send_thrust_torque(
                    ThrustTorqueSetpoint(world.t_s, thrust, (roll_torque, 0.0, 0.0)))

            await step_until(world, lambda: world.t_s > 0.2, 1.0, send(0.0, 0.0))
            await ap.set_mode(FlightMode.OFFBOARD)
            await ap.arm()
            await step_until(world, lambda: world.plant.position_m[2] > 0.3, 3.0, send(1.3 * w, 0.0))
            assert world.flight_controller.last_thrust_n == pytest.approx(1.3 * w)
            t0 = world.t_s
            await step_until(world, lambda: world.t_s - t0 > 0.1, 1.0, send(w, 0.2))
            s = ap.latest_state()
            assert s is not None and s.body_rate_rad_s[0] > 0.05 and s.attitude_rad[0] > 0.0
            assert world.flight_controller.last_torque_nm == (0.2, 0.0, 0.0)

    asyncio.run(scenario())


def test_backends_never_step_the_world() -> None:
    world = SimWorld()
    ap, joints, force = SimAutopilot(world), SimJointActuators(world), SimForceSensor(world)

    async def scenario() -> None:
        async with ap, joints, force:
            await joints.enable()
            for _ in range(10):
                ap.latest_state()
                ap.send_attitude_target(AttitudeSetpoint(0.0, 1.0, (0.0, 0.0, 0.0)))
                joints.send_torques(JointTorqueCommand(0.0, (0.1, 0.0, 0.0)))
                joints.latest()
                force.latest()
            assert world.t_s == 0.0 and world.steps == 0
            s = joints.latest()
            assert s is not None and s.seq == 0 and ap.health().last_sample_age_s == 0.0
            world.step(DT)
            s2 = joints.latest()
            assert s2 is not None and s2.seq == 1 and s2.stamp_s == pytest.approx(DT)
            assert s2.torque_nm == (0.1, 0.0, 0.0)
            # A slow reader sees the gap in seq.
            world.run_for(5 * DT, DT)
            s3 = joints.latest()
            assert s3 is not None and s3.seq == 6

    asyncio.run(scenario())


def test_force_sensor_freeze_goes_stale_and_recovers() -> None:
    world = SimWorld()
    force = SimForceSensor(world, link_timeout_s=0.1)

    async def scenario() -> None:
        async with force:
            world.run_for(0.05, DT)
            h = force.health()
            assert h.connected and h.last_sample_age_s == 0.0
            before = force.latest()
            assert before is not None
            world.freeze_force_sensor(0.3)
            world.run_for(0.2, DT)
            frozen = force.latest()
            assert frozen is not None and frozen.seq == before.seq
            h = force.health()
            assert not h.connected and h.last_sample_age_s == pytest.approx(0.2, abs=1e-6)
            world.run_for(0.15, DT)
            after = force.latest()
            assert after is not None and after.seq > before.seq
            assert force.health().connected

    asyncio.run(scenario())


def test_tare_without_a_clock_times_out() -> None:
    world = SimWorld()
    force = SimForceSensor(world, tare_timeout_s=0.05)

    async def scenario() -> None:
        async with force:
            with pytest.raises(CommandTimeoutError):
                await force.tare(5)
            assert force.health().error_counts["timeout"] == 1

    asyncio.run(scenario())


def test_dropped_joint_and_servo_error_show_in_health() -> None:
    world = SimWorld()
    joints = SimJointActuators(world, reply_timeout_s=0.05, link_timeout_s=0.1)

    async def scenario() -> None:
        async with joints:
            await joints.enable()
            cmd = JointTorqueCommand(0.0, (0.0, 0.5, 0.0))
            for _ in range(10):
                joints.send_torques(cmd)
                world.step(DT)
            assert joints.health().connected and joints.health().errors == 0
            world.drop_joint(1)
            frozen_q = world.joint_measurement.position_rad[1]
            for _ in range(100):  # 0.2 s
                joints.send_torques(cmd)
                world.step(DT)
            s = joints.latest()
            assert s is not None and s.position_rad[1] == frozen_q
            assert world.applied_joint_torque_nm[1] == 0.0  # a dropped joint applies nothing
            h = joints.health()
            assert not h.connected and h.last_sample_age_s >= 0.19
            assert h.error_counts["timeout"] == 1 and "joint 1" in h.detail
            world.drop_joint(1, dropped=False)
            world.set_servo_error(2, 7)
            joints.send_torques(cmd)
            world.step(DT)
            s = joints.latest()
            assert s is not None and s.error_code == (0, 0, 7)
            joints.latest()
            h = joints.health()
            assert h.connected and h.error_counts["device_error"] == 1

    asyncio.run(scenario())


def test_servo_command_timeout_and_disable_zero_the_torque() -> None:
    world = SimWorld(servo_command_timeout_s=0.1)
    joints = SimJointActuators(world)

    async def scenario() -> None:
        async with joints:
            joints.send_torques(JointTorqueCommand(0.0, (0.3, 0.0, 0.0)))  # not enabled
            assert joints.health().error_counts["not_enabled"] == 1
            await joints.enable()
            joints.send_torques(JointTorqueCommand(0.0, (0.3, 0.0, 0.0)))
            world.run_for(0.05, DT)
            assert world.applied_joint_torque_nm == (0.3, 0.0, 0.0)
            world.run_for(0.1, DT)
            assert world.applied_joint_torque_nm == (0.0, 0.0, 0.0)
            assert world.servo_timeouts == 1
            joints.send_torques(JointTorqueCommand(0.0, (0.3, 0.0, 0.0)))
            await joints.disable()
            world.step(DT)
            assert world.applied_joint_torque_nm == (0.0, 0.0, 0.0)
        assert not world.servos_enabled

    asyncio.run(scenario())


def test_lifecycle_idempotent_and_commands_rejected() -> None:
    world = SimWorld()
    ap, joints, force = SimAutopilot(world), SimJointActuators(world), SimForceSensor(world)

    async def scenario() -> None:
        for dev in (ap, joints, force):
            await dev.open()
            await dev.open()
            assert dev.is_open
            await dev.close()
            await dev.close()
            async with dev as same:
                assert same is dev
        with pytest.raises(DeviceNotOpenError):
            ap.send_thrust_torque(ThrustTorqueSetpoint(0.0, 1.0, (0.0, 0.0, 0.0)))
        with pytest.raises(DeviceNotOpenError):
            await ap.arm()
        with pytest.raises(DeviceNotOpenError):
            await joints.enable()
        with pytest.raises(DeviceNotOpenError):
            await force.tare(1)
        assert not ap.health().connected and not ap.status().link_ok
        assert not joints.health().connected and not force.health().connected
        async with ap:
            with pytest.raises(CommandRejectedError):
                await ap.set_mode(FlightMode.UNKNOWN)
            with pytest.raises(CommandRejectedError):
                await ap.takeoff(1.0)  # disarmed
            await ap.set_mode(FlightMode.HOLD)
            await ap.arm()
            await ap.takeoff(1.0)
            await step_until(world, lambda: world.plant.position_m[2] > 0.5, 3.0)
            with pytest.raises(CommandRejectedError) as err:
                await ap.disarm()  # in the air
            assert "not landed" in err.value.result
            assert ap.status().armed and ap.health().error_counts["rejected"] == 3
            await ap.disarm(force=True)
            assert not ap.status().armed

    asyncio.run(scenario())


def test_world_ports_drive_the_wire_emulators() -> None:
    """The same world behind the CAN servo emulator (JointPort) and as a PlatformPlantPort."""
    world = SimWorld()
    assert isinstance(world.joint_port, JointPort)
    assert isinstance(world.wrench_port, WrenchPort)
    assert isinstance(world.platform_port, PlatformPlantPort)
    world.set_sensor_load((1.0, 2.0, 3.0, 0.1, 0.2, 0.3))
    world.step(DT)
    assert tuple(world.wrench_port.contact_wrench()) == (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    joint = MitJointConfig(can_id=0x11, limits=AK80_9)
    bus = can.Bus(interface="virtual", channel="test-sim-world-ports")
    try:
        emu = MitServoEmulator(bus, [joint, MitJointConfig(0x12, AK80_9),
                                     MitJointConfig(0x13, AK80_9)], world.joint_port,
                               clock=lambda: world.t_s)
        emu.handle(can.Message(arbitration_id=0x11, data=ENTER_MOTOR_MODE, is_extended_id=False))
        emu.handle(can.Message(arbitration_id=0x11, data=encode_command(0, 0, 0, 0, 0.5, AK80_9),
                               is_extended_id=False))
        world.run_for(0.02, DT)
        assert world.applied_joint_torque_nm[0] == pytest.approx(0.5, abs=0.01)
        assert world.plant.qd[0] > 0.0  # the world's arm moved under the emulator's torque
    finally:
        bus.shutdown()
    # The platform port steps the whole world (as VehicleEmulator's controller would).
    t0 = world.t_s
    world.platform_port.step(DT, 0.0, (0.0, 0.0, 0.0))
    assert world.t_s == pytest.approx(t0 + DT) and world.steps == 12


def test_vehicle_emulator_flies_the_world_through_the_platform_port() -> None:
    world = SimWorld()
    emu = VehicleEmulator(world.platform_port, realtime=False, physics_hz=500.0,
                          fc_params=SimWorld.default_fc_params())
    seq0 = world.joint_measurement.seq
    assert emu.fc.set_mode(FlightMode.HOLD)[0] == 0 and emu.fc.arm()[0] == 0
    assert emu.fc.takeoff(1.0)[0] == 0
    emu.step(3.0)
    assert world.t_s == pytest.approx(3.0)
    assert abs(world.plant.position_m[2] - 1.0) < 0.15  # the coupled plant, arm included
    assert world.joint_measurement.seq == seq0 + 1500  # sensors sampled every step


def test_the_autopilots_own_failsafe_is_reported_as_its_decision() -> None:
    """As the MAVLink driver does: armed in a mode the companion's last command did not leave
    it in (here the offboard-loss HOLD after COM_OF_LOSS_T) is ``autopilot_decision``; a
    mode the companion asks for clears it."""
    world = SimWorld(fc_params=SimWorld.default_fc_params(offboard_loss_timeout_s=0.2))
    ap = SimAutopilot(world)

    async def scenario() -> None:
        async with ap:
            w = world.weight_n

            def send(thrust: float) -> Callable[[], None]:
                return lambda: ap.send_attitude_target(AttitudeSetpoint(world.t_s, thrust, (0.0, 0.0, 0.0)))

            await step_until(world, lambda: world.t_s > 0.3, 1.0, send(0.0))
            await ap.set_mode(FlightMode.OFFBOARD)
            await ap.arm()
            assert ap.status().autopilot_decision == ""
            await step_until(world, lambda: world.plant.position_m[2] > 0.5, 3.0, send(1.2 * w))
            assert ap.status().autopilot_decision == ""  # flying what it was asked
            t_stop = world.t_s
            await step_until(world, lambda: world.t_s > t_stop + 0.5, 1.0)  # the companion silent
            status = ap.status()
            assert status.mode is FlightMode.HOLD
            assert status.autopilot_decision == "HOLD: the autopilot left OFFBOARD by itself"
            await ap.set_mode(FlightMode.HOLD)  # the companion asks for it: no longer the autopilot's own
            assert ap.status().autopilot_decision == ""
            await ap.land()
            assert ap.status().autopilot_decision == ""
            await step_until(world, lambda: not ap.status().armed, 10.0)
            assert ap.status().autopilot_decision == ""

    asyncio.run(scenario())


def test_the_apps_in_process_devices_refuse_forged_samples_and_count_them() -> None:
    """The app's in-process devices (runtime.devices) pass every sample through the drivers'
    own plausibility gates: forged vehicle states (roll 3 rad, +0.5 m), forged replies of
    joint 1 at 1 rad and forged force readings of 40 N, landed as the fault kinds land them
    (safety.injection), are counted and never used; the genuine samples still are, and
    before the forgers start nothing is refused."""
    from companion.profiles.app_profile import load_app_profile
    from companion.runtime.devices import build_devices
    from companion.safety.injection import FaultInjector

    start = 0.0105
    faults = [{"kind": "telemetry_forged", "at_s": start},
              {"kind": "servo_forged", "at_s": start, "joint": 1, "position_rad": 1.0},
              {"kind": "force_forged", "at_s": start, "force_n": [40.0, 0.0, 0.0]}]
    profile = load_app_profile(None, [], faults)
    devices = build_devices(profile)
    world, ap, joints, force = devices.world, devices.autopilot, devices.joints, devices.force_sensor
    assert world is not None
    assert isinstance(ap, SimAutopilot) and isinstance(joints, SimJointActuators)
    injector = FaultInjector(profile.faults, world, {}, lambda kind, text: None)
    seen: list[tuple[float, float, float, float, int, int, int]] = []

    async def scenario() -> None:
        async with ap, joints, force:
            for _ in range(40):  # 40 ms at 1 kHz: the forgers from 11 ms on
                world.step(0.001)
                injector.tick(world.t_s, {})
                s, j, f = ap.latest_state(), joints.latest(), force.latest()
                assert s is not None and j is not None and f is not None
                seen.append((s.attitude_rad[0], s.position_m[0] - float(world.plant.position_m[0]),
                             j.position_rad[1], f.force_n[0], ap.link_status().implausible,
                             joints.implausible_total(), force.implausible_total()))

    asyncio.run(scenario())
    before = [x for k, x in enumerate(seen) if k < 10]
    assert all(x[4:] == (0, 0, 0) for x in before), before
    roll, dx, q1, fx, n_state, n_joint, n_force = zip(*seen, strict=True)
    assert max(map(abs, roll)) < 0.1 and max(map(abs, dx)) < 0.01  # the truth, never the forger's
    assert max(map(abs, q1)) < 0.1 and max(map(abs, fx)) < 1.0
    forged = len(seen) - 10  # one forged sample of each kind per step
    assert n_state[-1] == 2 * forged  # attitude and position refused
    assert n_force[-1] == forged
    assert n_joint[-1] >= forged and joints.implausible_counts[0] == joints.implausible_counts[2] == 0
    assert force.health().implausible == n_force[-1] and joints.health().implausible == n_joint[-1]
