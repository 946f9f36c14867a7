"""Per-device backends chosen in the profile: a real MAVLink autopilot link with a simulated
arm and force sensor, and the wire mode, built by companion.runtime.devices and opened for real."""

from __future__ import annotations

import asyncio

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.drivers.base import JointTorqueCommand
from companion.profiles.app_profile import load_app_profile
from companion.profiles.profile import ProfileError
from companion.runtime.devices import build_devices
from companion.sim.quadrotor import QuadrotorPlant
from companion.sim.vehicle_emulator import VehicleEmulator


def test_a_mavlink_autopilot_flies_with_a_simulated_arm_and_force_sensor() -> None:
    async def main() -> None:
        emulator = VehicleEmulator(QuadrotorPlant(), flavour="px4", realtime=True)
        await emulator.start()
        host, port = emulator.address
        profile = load_app_profile(None, [
            "devices.autopilot.backend=mavlink", f"devices.autopilot.url=udpout:{host}:{port}",
            "platform.output_mode=attitude",
        ])
        devices = build_devices(profile)
        assert devices.description["autopilot"].startswith("mavlink udpout")
        assert devices.description["joints"] == "sim (in-process)"
        try:
            for dev in (devices.autopilot, devices.joints, devices.force_sensor):
                await dev.open()
            for _ in range(400):
                assert devices.world is not None
                devices.world.step(0.002)
                await asyncio.sleep(0.002)
                if devices.autopilot.status().link_ok and devices.autopilot.latest_state() is not None:
                    break
            assert devices.autopilot.status().link_ok
            assert devices.autopilot.latest_state() is not None
            # the pose streams at the rate the contact was validated at (devices.autopilot.telemetry_rate_hz)
            for _ in range(100):
                devices.world.step(0.002)
                await asyncio.sleep(0.002)
            intervals = emulator.stream_intervals_s
            assert intervals[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(1 / 250)
            assert intervals[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(1 / 250)
            await devices.joints.enable()
            devices.joints.send_torques(JointTorqueCommand(0.0, (0.1, 0.0, 0.0)))
            sample = devices.joints.latest()
            assert sample is not None and len(sample.position_rad) == 3
            assert devices.force_sensor.latest() is not None
        finally:
            for dev in (devices.joints, devices.force_sensor, devices.autopilot):
                await dev.close()
            await emulator.stop()

    asyncio.run(main())


def test_the_wire_mode_builds_the_real_drivers_against_the_emulators() -> None:
    devices = build_devices(load_app_profile(None, ["platform.output_mode=attitude"]), wire=True)
    assert "vehicle emulator" in devices.description["autopilot"]
    assert "virtual bus" in devices.description["joints"]
    assert "virtual bus" in devices.description["force_sensor"]
    assert type(devices.autopilot).__name__ == "MavlinkAutopilot"
    assert type(devices.joints).__name__ == "CanJointActuators"
    assert type(devices.force_sensor).__name__ == "CanForceSensor"
    assert len(devices.start) == 1 and len(devices.stop) == 3  # CAN emulators: no threads


def test_the_wire_mode_steps_the_can_emulators_with_the_world() -> None:
    """A torque command is taken by the servo at the end of the next physics step (and acts
    from the one after, as in-process), and its reply is handed over at the next read of the
    polled link (no receive thread in between)."""

    async def main() -> None:
        devices = build_devices(load_app_profile(None, ["platform.output_mode=attitude"]), wire=True)
        assert devices.physics_step is not None and devices.world is not None
        try:
            for dev in (devices.joints, devices.force_sensor):
                await dev.open()
            enable = asyncio.ensure_future(devices.joints.enable())
            for _ in range(50):  # ENTER_MOTOR_MODE is answered on the physics steps
                devices.physics_step(0.001)
                await asyncio.sleep(0)
                if enable.done():
                    break
            await enable
            t_before = devices.world.t_s
            devices.joints.send_torques(JointTorqueCommand(t_before, (0.5, 0.0, 0.0)))
            before = devices.joints.latest()
            devices.physics_step(0.001)
            after = devices.joints.latest()
            assert before is not None and after is not None and after.seq > before.seq
            devices.physics_step(0.001)  # the servo took the command at the end of the last step
            assert devices.world.applied_joint_torque_nm[0] == pytest.approx(0.5, abs=0.01)
            assert devices.force_sensor.latest() is not None
        finally:
            for dev in (devices.joints, devices.force_sensor):
                await dev.close()
            for stop in devices.stop:
                await stop()

    asyncio.run(main())


def test_a_mavlink_autopilot_needs_the_attitude_output_mode() -> None:
    overrides = ["devices.autopilot.backend=mavlink", "devices.autopilot.url=udpout:127.0.0.1:1"]
    with pytest.raises(ProfileError, match=r"platform\.output_mode"):
        load_app_profile(None, overrides)


def test_a_can_device_profile_names_its_fields() -> None:
    with pytest.raises(ProfileError) as err:
        load_app_profile(None, ["devices.joints.backend=can"])
    # the YAML path, without pydantic's union tag ("devices.joints.can.servos")
    assert "devices.joints.servos: Field required" in str(err.value)
    assert "exactly 3 items" in str(err.value)
