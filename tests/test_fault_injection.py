"""Fault injection into the simulation: each kind lands where it should and is undone."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from companion.drivers.base import AttitudeSetpoint, CommandTimeoutError, FlightMode, JointTorqueCommand
from companion.profiles.profile import CONFIG_DIR
from companion.safety.faults import validate_fault_args
from companion.safety.injection import FaultInjector
from companion.sim.backends import SimAutopilot, SimForceSensor, SimJointActuators
from companion.sim.world import SimWorld

DBC = CONFIG_DIR / "can" / "robotous_rft.dbc"


def faults(*args: str) -> list:  # type: ignore[type-arg]
    """Validated fault models from --fault strings."""
    from companion.safety.faults import _OneFault

    return [_OneFault.model_validate({"fault": e}).fault for e in validate_fault_args(list(args))]


def injector(world: SimWorld, *args: str, emulators: dict | None = None) -> tuple[FaultInjector, list[str]]:  # type: ignore[type-arg]
    events: list[str] = []
    inj = FaultInjector(faults(*args), world, emulators or {}, lambda k, x: events.append(f"{k}: {x}"))
    return inj, events


def test_a_fault_starts_at_its_time_and_is_undone_after_its_duration() -> None:
    world = SimWorld(wall=1.0)
    inj, events = injector(world, "servo_error@0.5:0.25,joint=2,code=7")
    for t in (0.0, 0.49):
        inj.tick(t, {})
        assert world.servo_error_code == [0, 0, 0]
    inj.tick(0.5, {})
    assert world.servo_error_code == [0, 0, 7]
    inj.tick(0.74, {})
    assert world.servo_error_code == [0, 0, 7]
    inj.tick(0.75, {})
    assert world.servo_error_code == [0, 0, 0]
    assert events == ["fault_injected: servo_error joint=2 code=7 for 0.25 s",
                      "fault_cleared: servo_error ended"]
    assert inj.applied == [{"kind": "servo_error", "t_s": 0.5, "duration_s": 0.25,
                            "text": "servo_error joint=2 code=7 for 0.25 s"}]


def test_a_phase_relative_fault_waits_for_its_phase() -> None:
    world = SimWorld(wall=1.0)
    inj, _ = injector(world, "battery_low@contact+1,voltage_v=12.5")
    inj.tick(5.0, {"arm": 1.0})
    assert world.battery_v == 16.4
    inj.tick(5.0, {"arm": 1.0, "contact": 4.5})
    assert world.battery_v == 16.4  # 0.5 s into the phase
    inj.tick(5.5, {"contact": 4.5})
    assert world.battery_v == 12.5
    inj.tick(1e6, {"contact": 4.5})
    assert world.battery_v == 12.5  # no duration: to the end of the flight


def test_link_loss_in_process_freezes_the_state_loses_setpoints_and_commands() -> None:
    world = SimWorld(wall=None)
    ap = SimAutopilot(world)
    asyncio.run(ap.open())
    world.step(0.001)
    before = ap.latest_state()
    assert before is not None and ap.status().link_ok
    inj, _ = injector(world, "link_loss@0:0.1")
    inj.tick(world.t_s, {})
    world.step(0.001)
    assert ap.latest_state() == before and not ap.status().link_ok and not ap.health().connected
    ap.send_attitude_target(AttitudeSetpoint(world.t_s, 20.0, (0.0, 0.0, 0.0)))
    assert ap.health().error_counts["link_down"] == 1
    with pytest.raises(CommandTimeoutError, match="link down"):
        asyncio.run(ap.set_mode(FlightMode.HOLD))
    inj.tick(world.t_s + 0.1, {})
    world.step(0.001)
    assert ap.status().link_ok and ap.latest_state() != before


def test_telemetry_loss_freezes_the_state_but_keeps_the_heartbeat() -> None:
    world = SimWorld(wall=None)
    ap = SimAutopilot(world)
    asyncio.run(ap.open())
    world.step(0.001)
    frozen = ap.latest_state()
    inj, _ = injector(world, "telemetry_loss@0")
    inj.tick(0.0, {})
    world.step(0.001)
    assert frozen is not None and ap.latest_state() == frozen
    assert ap.status().link_ok  # the heartbeat goes on: only the state's age tells
    world.run_for(0.6, 0.001)
    assert ap.latest_state() == frozen and not ap.status().link_ok  # older than link_timeout_s
    asyncio.run(ap.set_mode(FlightMode.HOLD))  # the uplink still carries commands
    assert world.flight_controller.mode.flight_mode is FlightMode.HOLD


def test_pilot_takeover_switches_the_flight_controller() -> None:
    world = SimWorld(wall=None)
    inj, _ = injector(world, "pilot_takeover@0,mode=manual")
    world.flight_controller.mode = world.flight_controller.mode.__class__.OFFBOARD
    inj.tick(0.0, {})
    assert world.flight_controller.mode.flight_mode is FlightMode.MANUAL


def test_force_sensor_faults_in_process() -> None:
    world = SimWorld(wall=1.0)
    sensor = SimForceSensor(world)
    asyncio.run(sensor.open())
    inj, _ = injector(world, "force_nan@0:0.01", "force_jump@0.02:0.01,jump_n=-20", "force_stale@0.04:0.01")
    inj.tick(0.0, {})
    world.step(0.001)
    sample = sensor.latest()
    assert sample is not None and math.isnan(sample.force_n[0])
    inj.tick(0.02, {})
    world.step(0.001)
    sample = sensor.latest()
    assert sample is not None and sample.force_n[0] == pytest.approx(-20.0)
    inj.tick(0.03, {})
    inj.tick(0.04, {})
    world.step(0.001)
    seq = sensor.latest().seq  # type: ignore[union-attr]
    world.step(0.001)
    assert sensor.latest().seq == seq  # type: ignore[union-attr]
    inj.tick(0.05, {})
    world.step(0.001)
    assert sensor.latest().seq > seq and world.sensor_load[0] == 0.0  # type: ignore[union-attr]


def test_servo_faults_in_process() -> None:
    world = SimWorld(wall=None)
    joints = SimJointActuators(world)
    asyncio.run(joints.open())
    asyncio.run(joints.enable())
    inj, _ = injector(world, "servo_silent@0:0.05,joint=1",
                      "servo_over_temperature@0,joint=0,temperature_c=99")
    inj.tick(0.0, {})
    for _ in range(30):
        joints.send_torques(JointTorqueCommand(world.t_s, (0.5, 0.5, 0.5)))
        world.step(0.001)
    assert joints.reply_age_s(1) == pytest.approx(0.03, abs=1e-9) and joints.reply_age_s(0) == 0.0
    assert world.applied_joint_torque_nm[1] == 0.0  # a silent joint applies no torque either
    assert joints.latest().temperature_c[0] == 99.0  # type: ignore[union-attr]
    inj.tick(0.05, {})
    assert 1 not in world.dropped_joints


def test_the_wall_surges_and_gives_way_over_the_fault_duration() -> None:
    world = SimWorld(wall=1.0)
    inj, _ = injector(world, "contact_force@0:0.01,surge_m=0.002")
    inj.tick(0.0, {})
    inj.tick(0.005, {})
    assert world.plant.wall is not None and world.plant.wall.x_wall_m == pytest.approx(0.999)
    inj.tick(0.01, {})
    assert world.plant.wall.x_wall_m == pytest.approx(0.998)
    inj.tick(1.0, {})
    assert world.plant.wall.x_wall_m == pytest.approx(0.998)  # it stays where it went
    inj2, _ = injector(world, "penetration@0:0.05,give_m=0.01")
    inj2.tick(0.0, {})
    inj2.tick(0.05, {})
    assert world.plant.wall.x_wall_m == pytest.approx(1.008)


def test_a_gust_is_added_and_taken_off_again() -> None:
    world = SimWorld(wall=None)
    inj, _ = injector(world, "geofence@0:1,force_n=[0, -30, 0]")
    inj.tick(0.0, {})
    assert world.ext_force_world_n == (0.0, -30.0, 0.0)
    inj.tick(1.0, {})
    assert world.ext_force_world_n == (0.0, 0.0, 0.0)


def test_app_level_faults_controller_nan_for_one_tick_and_the_overrun_factor() -> None:
    world = SimWorld(wall=None)
    inj, _ = injector(world, "controller_nan@0", "arm_overrun@1:0.1,period_factor=4")
    assert not inj.controller_nan() and inj.arm_period_factor() == 1
    inj.tick(0.0, {})
    assert inj.controller_nan()  # one arm tick
    assert not inj.controller_nan()
    inj.tick(1.0, {})
    assert inj.arm_period_factor() == 4
    inj.tick(1.1, {})
    assert inj.arm_period_factor() == 1


def test_wire_faults_go_to_the_emulators(tmp_path: Path) -> None:
    from companion.drivers.can.mit_codec import MIT_PRESETS, MitJointConfig
    from companion.sim.can_devices import ForceSensorEmulator, MitServoEmulator
    from companion.sim.vehicle_emulator import VehicleEmulator

    world = SimWorld(wall=1.0)
    vehicle = VehicleEmulator(world.platform_port, realtime=False)
    joints = [MitJointConfig(can_id=11 + i, limits=MIT_PRESETS["AK80-9"]) for i in range(3)]
    servos = MitServoEmulator("fault-injection-test", joints, world.joint_port)
    sensor = ForceSensorEmulator("fault-injection-test", world.wrench_port, DBC)
    sensor.streaming = True
    emulators = {"autopilot": vehicle, "joints": servos, "force_sensor": sensor}
    try:
        inj, _ = injector(world, "link_loss@0:1", "battery_low@0,voltage_v=12", "servo_silent@0:1,joint=2",
                          "servo_error@0:1,joint=0,code=3", "force_stale@0:1", emulators=emulators)
        inj.tick(0.0, {})
        assert vehicle.silent and vehicle.battery_v == 12.0
        vehicle.receive_datagram(b"\xfd\x00", ("127.0.0.1", 1))
        assert vehicle.stats["lost_link_down"] == 1
        assert servos.silent == [False, False, True] and servos.error_code == [3, 0, 0]
        assert not sensor.streaming and world.servo_error_code == [0, 0, 0]  # not the world's
        inj.tick(1.0, {})
        assert not vehicle.silent and servos.silent == [False, False, False]
        assert servos.error_code == [0, 0, 0]
        assert sensor.streaming
        inj2, _ = injector(world, "pilot_takeover@0", "telemetry_loss@0:1", emulators=emulators)
        inj2.tick(0.0, {})
        assert vehicle.fc.mode.flight_mode is FlightMode.HOLD
        sent: list[bytes] = []
        vehicle._transmit = lambda buf, raw=False: sent.append(buf)  # type: ignore[method-assign]
        vehicle._send_stream(next(iter(vehicle.stream_intervals_s)))
        assert sent == []
    finally:
        servos.stop()
        sensor.stop()
