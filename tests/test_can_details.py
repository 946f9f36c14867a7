"""MIT servo details found against real firmware: reply lengths 6/7/8, encoder wrap-around
at ±12.5 rad, the per-model temperature offset, a failed EXIT at shutdown, the CAN ID
range. Real python-can frames on a virtual bus between the driver and the emulator,
stepped in lockstep on a test clock (deterministic: no thread, no wall-clock race).
"""

from __future__ import annotations

import asyncio
import logging
import math
import uuid
from collections.abc import Sequence
from typing import Any

import can
import pytest

from companion.drivers.base import DriverConfigError, JointTorqueCommand
from companion.drivers.can.bus import CanBusConfig
from companion.drivers.can.mit_codec import (
    AK70_10,
    AK80_9,
    MAX_MOTOR_ID,
    MitJointConfig,
    MitPositionUnwrapper,
    decode_reply,
    encode_reply,
)
from companion.drivers.can.servos import CanJointActuators
from companion.profiles.app_profile import CanJointsDevice, ServoCfg
from companion.runtime.devices import _joint_configs
from companion.sim.can_devices import MitServoEmulator


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Kinematic:
    """A JointPort whose joints follow positions the test sets (rad, rad/s)."""

    def __init__(self, n: int) -> None:
        self.q = [0.0] * n
        self.qd = [0.0] * n
        self.tau = [0.0] * n

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        return tuple(self.q), tuple(self.qd), tuple(self.tau)

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        self.tau = [float(t) for t in torques]


class Rig:
    """Driver and emulator on one virtual channel, stepped together on ``clock``."""

    def __init__(self, joints: Sequence[MitJointConfig],
                 driver_joints: Sequence[MitJointConfig] | None = None, **emulator_kw: Any) -> None:
        self.channel = f"test-can-details-{uuid.uuid4().hex[:8]}"
        self.clock = Clock()
        self.port = Kinematic(len(joints))
        self.emu_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emulator = MitServoEmulator(self.emu_bus, joints, self.port, clock=self.clock,
                                         **emulator_kw)
        self.driver = CanJointActuators(CanBusConfig("virtual", self.channel, polled=True),
                                        driver_joints or joints, "arm.can", clock=self.clock)

    async def _service(self, stop: asyncio.Event, advance_s: float = 0.0) -> None:
        while not stop.is_set():
            self.emulator.service(self.clock.t)
            self.clock.t += advance_s
            await asyncio.sleep(0.0005)

    async def serviced(self, coro: object, advance_s: float = 0.0005) -> None:
        """Await ``coro`` (enable, close) while the emulator answers and the clock runs."""
        stop = asyncio.Event()
        task = asyncio.create_task(self._service(stop, advance_s))
        try:
            await coro  # type: ignore[misc]
        finally:
            stop.set()
            await task

    async def start(self) -> None:
        await self.driver.open()
        stop = asyncio.Event()
        task = asyncio.create_task(self._service(stop))
        try:
            await self.driver.enable()
        finally:
            stop.set()
            await task

    def tick(self, dt: float = 0.001, torques: Sequence[float] | None = None) -> None:
        n = self.driver.joint_count
        self.driver.send_torques(JointTorqueCommand(self.clock.t, tuple(torques or (0.0,) * n)))
        self.emulator.service(self.clock.t)
        self.driver.latest()
        self.clock.t += dt

    async def close(self) -> None:
        await self.serviced(self.driver.close())
        self.emu_bus.shutdown()


def run(coro: object) -> None:
    asyncio.run(asyncio.wait_for(coro, timeout=20))  # type: ignore[arg-type]


# -- reply lengths -------------------------------------------------------------------------


@pytest.mark.parametrize("length", [6, 7, 8])
def test_decode_reply_of_each_length(length: int) -> None:
    data = encode_reply(0x21, 1.25, -3.0, 2.0, 55.0, 3, AK80_9, length=length)
    assert len(data) == length
    reply = decode_reply(data, AK80_9)
    assert reply.motor_id == 0x21
    assert reply.position_rad == pytest.approx(1.25, abs=2 * 25 / 65535)
    assert reply.velocity_rad_s == pytest.approx(-3.0, abs=2 * 100 / 4095)
    assert reply.torque_nm == pytest.approx(2.0, abs=2 * 36 / 4095)
    if length >= 7:
        assert reply.temperature_c == 55.0
    else:
        assert math.isnan(reply.temperature_c)
    assert reply.error_code == (3 if length == 8 else 0)


@pytest.mark.parametrize("length", [0, 5, 9])
def test_other_reply_lengths_are_refused(length: int) -> None:
    from companion.drivers.can.codec_errors import CanCodecError

    with pytest.raises(CanCodecError, match="6, 7 or 8 bytes"):
        decode_reply(bytes(length), AK80_9)


@pytest.mark.parametrize("length", [6, 7])
def test_driver_reads_short_replies(length: int) -> None:
    joints = (MitJointConfig(can_id=0x21), MitJointConfig(can_id=0x22, limits=AK70_10, direction=-1))

    async def main() -> None:
        rig = Rig(joints, reply_length=length, temperature_c=35.0)
        rig.port.q = [0.4, -0.7]
        await rig.start()
        for k in range(1, 60):
            rig.port.q = [0.4 + 0.001 * k, -0.7]
            rig.tick()
        s = rig.driver.latest()
        assert s is not None
        assert s.position_rad[0] == pytest.approx(rig.port.q[0], abs=1e-3)
        assert s.position_rad[1] == pytest.approx(-0.7, abs=1e-3)
        if length == 7:
            assert s.temperature_c == (35.0, 35.0)
        else:
            assert all(math.isnan(t) for t in s.temperature_c)
        assert s.error_code == (0, 0)
        counts = rig.driver.health().error_counts
        assert counts.get("decode", 0) == 0 and counts.get("implausible", 0) == 0
        await rig.close()

    run(main())


# -- wrap-around -------------------------------------------------------------------------


def test_unwrapper_adds_whole_spans() -> None:
    u = MitPositionUnwrapper(12.5)
    assert u.unwrap(12.4) == 12.4
    u.accept(12.4)
    assert u.unwrap(-12.45) == pytest.approx(12.55)  # crossed +12.5
    u.accept(12.55)
    assert u.unwrap(-12.3) == pytest.approx(12.7)
    u.accept(-12.3 + 25.0)
    assert u.unwrap(12.3) == pytest.approx(12.3)  # back across the wrap


def test_joint_stays_continuous_across_the_encoder_wrap() -> None:
    """The motor turns from 12.0 to 13.5 rad (past the +12.5 rad end of the 16-bit field)
    and back at 5 rad/s; the emulated firmware wraps the field, the driver's joint angle
    follows the truth and no reply is refused as a jump."""
    joints = (MitJointConfig(can_id=0x21, zero_offset_rad=0.3),)

    async def main() -> None:
        rig = Rig(joints, position_wraps=True)
        rig.port.q = [12.0 + 0.3]
        await rig.start()
        worst = 0.0
        for k in range(600):
            motor = 12.0 + 5.0 * 0.001 * (k if k < 300 else 600 - k)
            rig.port.q = [motor + 0.3]
            rig.port.qd = [5.0 if k < 300 else -5.0]
            rig.tick()
            s = rig.driver.latest()
            assert s is not None
            worst = max(worst, abs(s.position_rad[0] - rig.port.q[0]))
        assert worst < 2e-3
        counts = rig.driver.health().error_counts
        assert counts.get("implausible", 0) == 0
        await rig.close()

    run(main())


# -- temperature offset per model ------------------------------------------------------------


def test_temperature_offset_is_per_model_and_overridable() -> None:
    device = CanJointsDevice(backend="can", interface="virtual", servos=[
        ServoCfg(can_id=0x11), ServoCfg(can_id=0x12, model="AK60-6"),
        ServoCfg(can_id=0x13, model="AK70-10", temperature_offset_c=0.0)])
    configs = _joint_configs(device)
    assert [c.temperature_offset_c for c in configs] == [40.0, 40.0, 0.0]


@pytest.mark.parametrize(("servo_offset", "driver_offset", "reads"), [(0.0, 0.0, 45.0), (40.0, 40.0, 45.0),
                                                                      (0.0, 40.0, 5.0)])
def test_driver_uses_the_joints_temperature_offset(servo_offset: float, driver_offset: float,
                                                   reads: float) -> None:
    """A servo that sends plain °C (offset 0) read with the CubeMars offset (40) is 40 °C
    low: the setting is what the reading depends on."""
    servo = (MitJointConfig(can_id=0x21, temperature_offset_c=servo_offset),)
    host = (MitJointConfig(can_id=0x21, temperature_offset_c=driver_offset),)

    async def main() -> None:
        rig = Rig(servo, driver_joints=host, temperature_c=45.0)
        await rig.start()
        for _ in range(5):
            rig.tick()
        s = rig.driver.latest()
        assert s is not None and s.temperature_c == (reads,)
        await rig.close()

    run(main())


# -- EXIT at shutdown ------------------------------------------------------------------------


def test_unconfirmed_exit_at_close_is_reported(caplog: pytest.LogCaptureFixture) -> None:
    joints = (MitJointConfig(can_id=0x21), MitJointConfig(can_id=0x22))

    async def main() -> None:
        rig = Rig(joints)
        await rig.start()
        rig.tick()
        rig.emulator.set_silent(1)  # joint 1 no longer answers (it still gets the frames)
        with caplog.at_level(logging.ERROR, logger="companion.drivers.can.servos"):
            await rig.serviced(rig.driver.close(), advance_s=0.001)
        problems = rig.driver.shutdown_problems
        assert len(problems) == 1 and "joints[1] (CAN ID 0x22)" in problems[0]
        assert "EXIT not confirmed" in problems[0]
        assert rig.driver.health().error_counts["exit_failed"] == 1
        assert rig.emulator.enabled == [False, False]  # the frames went out to both
        assert any("still be in motor mode" in r.getMessage() for r in caplog.records)
        rig.emu_bus.shutdown()

    run(main())


def test_exit_frame_not_sent_at_close_is_reported(caplog: pytest.LogCaptureFixture) -> None:
    joints = (MitJointConfig(can_id=0x21),)

    async def main() -> None:
        rig = Rig(joints)
        await rig.start()
        rig.tick()
        bus = rig.driver._link.bus

        def refuse(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("transmit buffer full")

        bus.send = refuse
        with caplog.at_level(logging.ERROR, logger="companion.drivers.can.servos"):
            await rig.serviced(rig.driver.close(), advance_s=0.001)
        assert rig.driver.shutdown_problems == ("arm.can.joints[0] (CAN ID 0x21): EXIT frame not sent",)
        assert rig.emulator.enabled == [True]  # it really is still in motor mode
        assert any("EXIT frame not sent" in r.getMessage() for r in caplog.records)
        rig.emu_bus.shutdown()

    run(main())


def test_confirmed_exit_at_close_reports_nothing() -> None:
    async def main() -> None:
        rig = Rig((MitJointConfig(can_id=0x21),))
        await rig.start()
        rig.tick()
        await rig.serviced(rig.driver.close())
        assert rig.driver.shutdown_problems == ()
        assert rig.emulator.enabled == [False]
        rig.emu_bus.shutdown()

    run(main())


# -- CAN ID range --------------------------------------------------------------------------


@pytest.mark.parametrize("can_id", [0, MAX_MOTOR_ID + 1, 0x7FF])
def test_can_ids_the_reply_cannot_carry_are_refused(can_id: int) -> None:
    with pytest.raises(DriverConfigError) as info:
        MitJointConfig(can_id=can_id).validate("devices.joints.servos[0]")
    assert info.value.field_path == "devices.joints.servos[0].can_id"
    assert "1..255" in str(info.value) and "one byte" in str(info.value)


def test_largest_id_the_reply_carries_is_accepted() -> None:
    MitJointConfig(can_id=MAX_MOTOR_ID).validate("x")
    assert decode_reply(encode_reply(MAX_MOTOR_ID, 0, 0, 0, 30, 0, AK80_9), AK80_9).motor_id == MAX_MOTOR_ID
