"""CAN backends against the emulators on a virtual bus: setup errors, bad input, faults.

Every bad-input test checks both halves of the rule: no exception out of the receive path
(the driver keeps working afterwards) and the fault is counted in ``health()``.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path

import can
import pytest

from companion.drivers.base import (
    CommandTimeoutError,
    DriverConfigError,
    JointTorqueCommand,
)
from companion.drivers.can.bus import CanBusConfig, CanLink, open_bus
from companion.drivers.can.force_sensor import CanForceSensor
from companion.drivers.can.mit_codec import AK70_10, AK80_9, MitJointConfig, encode_reply
from companion.drivers.can.servos import CanJointActuators
from companion.sim.can_devices import ForceSensorEmulator, MitServoEmulator

REPO = Path(__file__).resolve().parents[1]
RFT_DBC = REPO / "config" / "can" / "robotous_rft.dbc"

JOINTS = (
    MitJointConfig(can_id=0x21, limits=AK80_9, direction=1, zero_offset_rad=0.0),
    MitJointConfig(can_id=0x22, limits=AK70_10, direction=-1, zero_offset_rad=0.5),
)


class Port:
    """Rigid inertia + viscous damping per joint, integrated per torque command."""

    def __init__(self, n: int, inertia: float = 0.01, damping: float = 0.02) -> None:
        self.q = [0.0] * n
        self.qd = [0.0] * n
        self.tau = [0.0] * n
        self.inertia, self.damping = inertia, damping
        self._t = time.monotonic()

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        return tuple(self.q), tuple(self.qd), tuple(self.tau)

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        now = time.monotonic()
        dt, self._t = min(now - self._t, 0.01), now
        for i in range(len(self.q)):
            self.qd[i] += (self.tau[i] - self.damping * self.qd[i]) / self.inertia * dt
            self.q[i] += self.qd[i] * dt
        self.tau = [float(t) for t in torques]


class Wrenches:
    def __init__(self) -> None:
        self.wrench: tuple[float, ...] = (0.0,) * 6

    def contact_wrench(self) -> Sequence[float]:
        return self.wrench


def channel() -> str:
    return f"test-can-{uuid.uuid4().hex[:8]}"


def run(coro: Awaitable[None]) -> None:
    asyncio.run(asyncio.wait_for(coro, timeout=20))


async def until(cond: Callable[[], bool], timeout: float = 1.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.002)


async def cycles(a: CanJointActuators, torques: Sequence[float], n: int) -> None:
    for _ in range(n):
        a.send_torques(JointTorqueCommand(time.monotonic(), tuple(torques)))
        await asyncio.sleep(0.003)


async def reads(a: CanJointActuators, q0: float, timeout: float = 2.0) -> bool:
    """Command cycles until joint 0 reads ``q0`` [rad] (the threaded emulator answers when
    it gets the GIL: on a loaded machine a fixed number of cycles is not enough)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        await cycles(a, (0.0, 0.0), 1)
        s = a.latest()
        if s is not None and abs(s.position_rad[0] - q0) < 1e-3:
            return True
    return False


# -- bus construction ------------------------------------------------------------------


def test_unknown_interface_names_the_field() -> None:
    with pytest.raises(DriverConfigError) as info:
        CanBusConfig("sockcan", "can0").validate("arm.can")
    assert info.value.field_path == "arm.can.interface"
    assert "socketcan" in str(info.value)


@pytest.mark.parametrize(
    ("config", "field"),
    [
        (CanBusConfig("virtual", ""), "arm.can.channel"),
        (CanBusConfig("virtual", "x", bitrate=2_000_000), "arm.can.bitrate"),
    ],
)
def test_bad_bus_values_name_the_field(config: CanBusConfig, field: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        open_bus(config, "arm.can")
    assert info.value.field_path == field


def test_missing_socketcan_channel_is_a_config_error() -> None:
    with pytest.raises(DriverConfigError) as info:
        open_bus(CanBusConfig("socketcan", "nonexistent-can9"), "arm.can")
    assert info.value.field_path == "arm.can.channel"


def test_virtual_bus_opens() -> None:
    bus = open_bus(CanBusConfig("virtual", channel()), "arm.can")
    bus.shutdown()


def test_bad_joint_config_names_the_field() -> None:
    cfg = CanBusConfig("virtual", channel())
    with pytest.raises(DriverConfigError) as info:
        CanJointActuators(cfg, (JOINTS[0], MitJointConfig(can_id=0x21)), "arm.can")
    assert info.value.field_path == "arm.can.joints[1].can_id"
    with pytest.raises(DriverConfigError) as info:
        CanJointActuators(cfg, (), "arm.can")
    assert info.value.field_path == "arm.can.joints"
    with pytest.raises(DriverConfigError) as info:
        CanJointActuators(cfg, (MitJointConfig(can_id=5, direction=0),), "arm.can")
    assert info.value.field_path == "arm.can.joints[0].direction"


def test_force_sensor_config_errors() -> None:
    cfg = CanBusConfig("virtual", channel())
    with pytest.raises(DriverConfigError) as info:
        CanForceSensor(cfg, REPO / "config" / "can" / "missing.dbc", "arm.force")
    assert info.value.field_path == "arm.force.dbc_path"
    with pytest.raises(DriverConfigError) as info:
        CanForceSensor(cfg, RFT_DBC, "arm.force", axes=("+x", "+x", "+z"))
    assert info.value.field_path == "arm.force.axes"
    with pytest.raises(DriverConfigError) as info:
        CanForceSensor(cfg, RFT_DBC, "arm.force", axes=("-x", "+y", "+z"))  # a mirror
    assert info.value.field_path == "arm.force.axes"


# -- servos: mapping, faults, bad input --------------------------------------------------


def servo_setup(**kwargs: float) -> tuple[str, Port, MitServoEmulator, CanJointActuators]:
    ch = channel()
    port = Port(len(JOINTS))
    emu = MitServoEmulator(ch, JOINTS, port, command_timeout_s=kwargs.pop("fw_timeout", 0.5))
    kwargs.setdefault("reply_timeout_s", 0.05)
    act = CanJointActuators(CanBusConfig("virtual", ch), JOINTS, "arm.can", **kwargs)
    return ch, port, emu, act


def test_joint_frame_mapping_matches_the_plant() -> None:
    """Direction and zero offset: what the driver reports is the plant's joint state, and a
    positive joint torque accelerates the plant's joint positively."""

    async def body() -> None:
        _, port, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                await cycles(act, (0.0, 0.0), 3)
                s = act.latest()
                assert s is not None
                # plant at q = 0: joint 1 reads 0; joint 2 (offset 0.5, mirrored) reads 0
                assert s.position_rad == pytest.approx((0.0, 0.0), abs=1e-3)
                await cycles(act, (0.5, 0.5), 15)
                assert port.qd[0] > 0.1 and port.qd[1] > 0.1
                assert port.tau == pytest.approx([0.5, 0.5], abs=0.01)
                s = act.latest()
                assert s is not None
                assert s.velocity_rad_s == pytest.approx(port.qd, abs=0.1)
                assert s.position_rad == pytest.approx(port.q, abs=0.01)
                assert s.torque_nm == pytest.approx((0.5, 0.5), abs=0.01)
        finally:
            emu.stop()

    run(body())


def test_latest_is_none_until_every_joint_answered() -> None:
    async def body() -> None:
        _, _, emu, act = servo_setup(enable_timeout_s=0.05)
        emu.silent[1] = True
        emu.start()
        try:
            async with act:
                with pytest.raises(CommandTimeoutError) as info:
                    await act.enable()
                assert "arm.can.joints[1]" in str(info.value)
                assert act.latest() is None
                assert act.health().error_counts["timeout"] == 1
                assert not act.health().connected
        finally:
            emu.stop()

    run(body())


def test_missing_replies_count_as_timeouts() -> None:
    async def body() -> None:
        _, _, emu, act = servo_setup(reply_timeout_s=0.02)
        emu.start()

        async def slow_cycles(n: int) -> None:
            for _ in range(n):
                act.send_torques(JointTorqueCommand(time.monotonic(), (0.0, 0.0)))
                await asyncio.sleep(0.03)

        try:
            async with act:
                await act.enable()
                await slow_cycles(3)
                assert act.health().error_counts.get("timeout", 0) == 0
                emu.drop_replies(0, 3)
                await slow_cycles(6)
                h = act.health()
                assert h.error_counts["timeout"] == 3
                assert "joint 0: no reply" in h.detail
                assert act.latest() is not None
        finally:
            emu.stop()

    run(body())


def test_error_code_and_over_temperature_are_reported() -> None:
    async def body() -> None:
        _, _, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                emu.inject_error(1, 2)
                emu.set_temperature(0, 95.0)  # above the default 80 °C limit
                # a step faster than a winding heats is believed once every reply confirmed
                # it for temperature_confirm_s (20 ms): 15 cycles take >= 45 ms
                await cycles(act, (0.0, 0.0), 15)
                s = act.latest()
                assert s is not None
                assert s.error_code == (0, 2)
                assert s.temperature_c[0] == 95.0
                h = act.health()
                assert h.error_counts["device_error"] == 1  # counted once, on change
                assert h.error_counts["over_temperature"] == 1
                assert "over-current" in h.detail and "over temperature" in h.detail
                emu.inject_error(1, 0)
                await cycles(act, (0.0, 0.0), 3)
                latest = act.latest()
                assert latest is not None and latest.error_code == (0, 0)
        finally:
            emu.stop()

    run(body())


def test_garbage_frames_are_counted_not_raised() -> None:
    async def body() -> None:
        _, _, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                await cycles(act, (0.0, 0.0), 2)
                before = act.latest()
                assert before is not None
                emu.send_raw(b"\x21\x00\x01")  # truncated reply
                emu.send_raw(b"")  # empty
                emu.send_raw(bytes(12)[:8].replace(b"\x00", b"\x55", 1))  # unknown motor 0x55
                emu.send_raw(encode_reply(0x21, 0, 0, 0, 30, 0, AK80_9), arbitration_id=0x22)
                emu.send_raw(b"\x01\x02", arbitration_id=0x700)  # someone else's frame
                await until(lambda: act.health().errors >= 4)
                h = act.health()
                assert h.error_counts["decode"] == 2
                assert h.error_counts["unknown_id"] == 2
                await cycles(act, (0.0, 0.0), 3)
                after = act.latest()
                assert after is not None and after.seq > before.seq
                assert act.health().errors == 4
        finally:
            emu.stop()

    run(body())


def test_clamped_and_nan_torques_are_counted() -> None:
    async def body() -> None:
        _, port, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                await cycles(act, (100.0, float("nan")), 2)
                assert act.health().error_counts["clamped"] == 4
                assert port.tau[0] == pytest.approx(18.0, abs=0.01)
                assert port.tau[1] == pytest.approx(0.0, abs=0.02)
        finally:
            emu.stop()

    run(body())


def test_send_before_enable_is_counted_and_not_sent() -> None:
    async def body() -> None:
        _, _, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                act.send_torques(JointTorqueCommand(0.0, (1.0, 1.0)))
                assert act.health().error_counts["not_enabled"] == 1
                await asyncio.sleep(0.02)
                assert emu.frames_received == 0
        finally:
            emu.stop()

    run(body())


def test_firmware_timeout_zeroes_the_command() -> None:
    async def body() -> None:
        _, port, emu, act = servo_setup(fw_timeout=0.03)
        emu.start()
        try:
            async with act:
                await act.enable()
                await cycles(act, (1.0, 1.0), 3)
                assert port.tau == pytest.approx([1.0, 1.0], abs=0.01)
                await until(lambda: emu.timeouts >= 2, timeout=1.0)
                assert port.tau == [0.0, 0.0]
        finally:
            emu.stop()

    run(body())


def test_disable_exits_motor_mode() -> None:
    async def body() -> None:
        _, port, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                await cycles(act, (1.0, 1.0), 3)
                await act.disable()
                assert emu.enabled == [False, False]
                assert port.tau == [0.0, 0.0]
                await act.enable()
            # close() exits motor mode too (the emulator thread may need a moment)
            await until(lambda: emu.enabled == [False, False])
        finally:
            emu.stop()

    run(body())


def test_zero_position_sets_encoder_zero() -> None:
    async def body() -> None:
        _, port, emu, act = servo_setup()
        emu.start()
        try:
            async with act:
                await act.enable()
                port.q[0] = 1.0
                assert await reads(act, 1.0)
                await act.zero_position(0)
                assert await reads(act, 0.0)
        finally:
            emu.stop()

    run(body())


# -- force sensor: streaming, staleness, bad input -----------------------------------------


def force_setup(**kwargs: float) -> tuple[Wrenches, ForceSensorEmulator, CanForceSensor]:
    ch = channel()
    port = Wrenches()
    emu = ForceSensorEmulator(ch, port, RFT_DBC, rate_hz=500.0)
    sensor = CanForceSensor(CanBusConfig("virtual", ch), RFT_DBC, "arm.force", **kwargs)
    return port, emu, sensor


def test_sensor_starts_and_stops_the_stream() -> None:
    async def body() -> None:
        _, emu, sensor = force_setup()
        emu.start()
        try:
            assert not emu.streaming
            async with sensor:
                await until(lambda: sensor.latest() is not None)
                assert emu.streaming
            await until(lambda: not emu.streaming)
        finally:
            emu.stop()

    run(body())


def test_staleness_shows_in_health() -> None:
    async def body() -> None:
        _, emu, sensor = force_setup(stale_timeout_s=0.02)
        emu.start()
        try:
            async with sensor:
                await until(lambda: sensor.health().connected)
                emu.streaming = False
                await asyncio.sleep(0.05)
                h = sensor.health()
                assert not h.connected
                assert h.last_sample_age_s > 0.02
        finally:
            emu.stop()

    run(body())


def test_out_of_sequence_and_garbage_sensor_frames_are_counted() -> None:
    async def body() -> None:
        port, emu, sensor = force_setup()
        port.wrench = (4.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        emu.start()
        try:
            async with sensor:
                await until(lambda: sensor.latest() is not None)
                emu.out_of_sequence_next(1)
                await until(lambda: sensor.health().error_counts.get("sequence", 0) >= 1)
                emu.send_first_half_only(1)
                await until(lambda: sensor.health().error_counts.get("sequence", 0) >= 2)
                emu.garbage_next(1)
                await until(lambda: sensor.health().error_counts.get("decode", 0) >= 1)
                n = sensor.health().samples
                await until(lambda: sensor.health().samples > n + 3)
                s = sensor.latest()
                assert s is not None and s.force_n[0] == pytest.approx(4.0, abs=0.02)
                h = sensor.health()
                assert h.connected
                assert set(h.error_counts) <= {"sequence", "decode"}
        finally:
            emu.stop()

    run(body())


def test_overload_status_is_reported() -> None:
    async def body() -> None:
        _, emu, sensor = force_setup()
        emu.start()
        try:
            async with sensor:
                emu.status = 0x04
                await until(lambda: (s := sensor.latest()) is not None and s.status == 0x04)
                assert sensor.health().error_counts["overload"] == 1
                assert "overload" in sensor.health().detail
        finally:
            emu.stop()

    run(body())


def test_tare_times_out_without_data() -> None:
    async def body() -> None:
        _, emu, sensor = force_setup(start_on_open=False)
        emu.start()
        try:
            async with sensor:
                with pytest.raises(CommandTimeoutError):
                    await sensor.tare(5, timeout_s=0.05)
                assert sensor.bias == (0.0,) * 6
        finally:
            emu.stop()

    run(body())


def test_device_bias_request_reaches_the_sensor() -> None:
    async def body() -> None:
        port, emu, sensor = force_setup()
        port.wrench = (2.0, 1.0, 0.0, 0.0, 0.0, 0.0)
        emu.start()
        try:
            async with sensor:
                await until(lambda: sensor.latest() is not None)
                assert sensor.request_device_bias()
                await until(
                    lambda: (s := sensor.latest()) is not None and abs(s.force_n[0]) < 0.02
                )
        finally:
            emu.stop()

    run(body())


def test_servos_and_sensor_share_one_link() -> None:
    """One bus, one Notifier: both drivers on a shared CanLink, each ignoring the other's
    frames (and the RFT's IDs 0x01/0x02 do not collide with servo IDs 0x21/0x22)."""

    async def body() -> None:
        ch = channel()
        port, wrenches = Port(len(JOINTS)), Wrenches()
        wrenches.wrench = (0.0, 0.0, 3.0, 0.0, 0.0, 0.0)
        servo_emu = MitServoEmulator(ch, JOINTS, port)
        force_emu = ForceSensorEmulator(ch, wrenches, RFT_DBC, rate_hz=500.0)
        servo_emu.start()
        force_emu.start()
        link = CanLink(CanBusConfig("virtual", ch), "arm.can")
        act = CanJointActuators(link, JOINTS, "arm.can", reply_timeout_s=0.05)
        sensor = CanForceSensor(link, RFT_DBC, "arm.force", axes=("+z", "+x", "+y"))
        try:
            async with act, sensor:
                await act.enable()
                await cycles(act, (0.1, 0.1), 10)
                s = sensor.latest()
                assert s is not None and s.force_n[0] == pytest.approx(3.0, abs=0.02)
                assert act.latest() is not None
                assert act.health().errors == 0, dict(act.health().error_counts)
                assert sensor.health().errors == 0, dict(sensor.health().error_counts)
            assert not link.is_open
        finally:
            servo_emu.stop()
            force_emu.stop()

    run(body())


def test_error_frames_are_counted() -> None:
    async def body() -> None:
        ch = channel()
        other = can.Bus(interface="virtual", channel=ch)
        sensor = CanForceSensor(CanBusConfig("virtual", ch), RFT_DBC, "arm.force")
        try:
            async with sensor:
                other.send(can.Message(is_error_frame=True, arbitration_id=0, data=b""))
                await until(lambda: sensor.health().error_counts.get("bus_error", 0) == 1)
        finally:
            other.shutdown()

    run(body())


def test_id_collision_on_a_shared_link_is_a_config_error() -> None:
    link = CanLink(CanBusConfig("virtual", channel()), "arm.can")
    CanJointActuators(link, (MitJointConfig(can_id=0x01), MitJointConfig(can_id=0x05)), "arm.can")
    with pytest.raises(DriverConfigError) as info:
        CanForceSensor(link, RFT_DBC, "arm.force")  # RFT sends on 0x001
    assert info.value.field_path == "arm.force.dbc_path"
    assert "0x001" in str(info.value) and "arm.can" in str(info.value)


def test_emulators_work_synchronously_without_threads() -> None:
    """``handle``/``emit_once``/``poll`` drive the emulators without their threads."""
    ch = channel()
    host = can.Bus(interface="virtual", channel=ch)
    wrenches = Wrenches()
    wrenches.wrench = (10.0, -4.0, 0.0, -0.125, 1.0, -1.0)
    force = ForceSensorEmulator(ch, wrenches, RFT_DBC)
    port = Port(len(JOINTS))
    servos = MitServoEmulator(ch, JOINTS, port, command_timeout_s=0.01)
    try:
        force.emit_once()
        f1, f2 = host.recv(0.1), host.recv(0.1)
        assert f1 is not None and f2 is not None
        assert (f1.arbitration_id, bytes(f1.data)) == (0x001, bytes.fromhex("0B01F4FF380000FF"))
        assert (f2.arbitration_id, bytes(f2.data)) == (0x002, bytes.fromhex("0607D0F830000000"))
        enter = can.Message(arbitration_id=0x21, data=b"\xff" * 7 + b"\xfc", is_extended_id=False)
        servos.handle(enter)
        reply = host.recv(0.1)
        assert reply is not None and reply.arbitration_id == 0 and reply.data[0] == 0x21
        assert servos.enabled == [True, False]
        cmd = can.Message(
            arbitration_id=0x21, data=bytes.fromhex("7FFF7FF000000871"), is_extended_id=False
        )
        servos.handle(cmd)  # 1 N·m pure torque command (hand vector of the codec tests)
        assert port.tau[0] == pytest.approx(1.0, abs=0.005)
        assert host.recv(0.1) is not None
        servos.poll(now=time.monotonic() + 1.0)  # firmware timeout
        assert port.tau == [0.0, 0.0] and servos.timeouts == 1
    finally:
        host.shutdown()
        force.stop()
        servos.stop()


def test_a_polled_link_delivers_frames_when_polled_and_only_then() -> None:
    async def main() -> None:
        channel = f"polled-{uuid.uuid4().hex}"
        link = CanLink(CanBusConfig("virtual", channel, polled=True), "test")
        got: list[int] = []
        link.subscribe(lambda msg: got.append(msg.arbitration_id))
        await link.open()
        peer = can.Bus(interface="virtual", channel=channel)
        try:
            for fid in (0x101, 0x102):
                peer.send(can.Message(arbitration_id=fid, data=b"\x00", is_extended_id=False))
            await asyncio.sleep(0.05)  # a Notifier thread would have delivered them by now
            assert got == []
            assert link.poll() == 2 and got == [0x101, 0x102]
            assert link.poll() == 0
        finally:
            peer.shutdown()
            await link.close()

    asyncio.run(main())


def test_readings_are_the_middle_of_their_quantisation_bin() -> None:
    """The MIT firmware truncates when it encodes, so the raw bin start is half a step low
    on average (12 mrad/s of velocity on an AK80-9); the driver reports the bin's middle:
    over a sweep of true values the mean error is far below half a step. (The peer answers
    each frame the driver sends, once, as a servo does: an unasked reply is refused.)"""
    joint = MitJointConfig(can_id=0x21, limits=AK80_9, direction=1, zero_offset_rad=0.0)

    async def main() -> None:
        ch = channel()
        act = CanJointActuators(CanBusConfig("virtual", ch, polled=True), (joint,), "arm.can")
        peer = can.Bus(interface="virtual", channel=ch)
        errors: dict[str, list[float]] = {"p": [], "v": [], "t": []}
        try:
            async with act:
                enabling = asyncio.create_task(act.enable())
                await asyncio.sleep(0.002)
                first = encode_reply(0x21, 0.3, -0.7, 0.0, 40.0, 0, AK80_9)
                peer.send(can.Message(arbitration_id=0x0, data=first, is_extended_id=False))
                await enabling
                for k in range(400):
                    p, v, t = 0.3 + 1.234e-5 * k, -0.7 + 3.1e-4 * k, 0.2 + 2.3e-4 * k
                    act.send_torques(JointTorqueCommand(0.0, (t,)))  # the command this reply answers
                    data = encode_reply(0x21, p, v, t, 40.0, 0, AK80_9)
                    peer.send(can.Message(arbitration_id=0x0, data=data, is_extended_id=False))
                    s = act.latest()
                    assert s is not None
                    errors["p"].append(s.position_rad[0] - p)
                    errors["v"].append(s.velocity_rad_s[0] - v)
                    errors["t"].append(s.torque_nm[0] - t)
        finally:
            peer.shutdown()
        steps = {"p": 25.0 / 65535, "v": 100.0 / 4095, "t": 36.0 / 4095}
        for name, errs in errors.items():
            assert abs(sum(errs) / len(errs)) < 0.1 * steps[name], name
            assert max(abs(e) for e in errs) <= 0.5 * steps[name] * (1 + 1e-6), name

    asyncio.run(main())


def test_replies_late_behind_a_stalled_loop_are_owed_until_due() -> None:
    """A loop that stalls sends five commands before it reads any reply (a loaded machine);
    the servo's five replies are all owed, none an excess. A reply is owed until
    4 * reply_timeout_s after its command: one later than that, with nothing else owed, is a
    second sender's."""
    joint = MitJointConfig(can_id=0x21, limits=AK80_9, direction=1, zero_offset_rad=0.0)
    now = [0.0]

    async def main() -> None:
        ch = channel()
        act = CanJointActuators(CanBusConfig("virtual", ch, polled=True), (joint,), "arm.can",
                                reply_timeout_s=0.005, clock=lambda: now[0])
        peer = can.Bus(interface="virtual", channel=ch)

        def reply() -> None:
            data = encode_reply(0x21, 0.3, 0.0, 0.1, 40.0, 0, AK80_9)
            peer.send(can.Message(arbitration_id=0x0, data=data, is_extended_id=False))

        try:
            async with act:
                enabling = asyncio.create_task(act.enable())
                await asyncio.sleep(0.002)
                reply()
                await enabling
                for _ in range(5):
                    act.send_torques(JointTorqueCommand(now[0], (0.1,)))
                    now[0] += 0.002
                for _ in range(5):
                    reply()
                now[0] += 0.002  # read 12 ms after the first command, 2 ms after the last
                assert act.latest() is not None
                assert act.health().error_counts.get("excess_reply", 0) == 0
                act.send_torques(JointTorqueCommand(now[0], (0.1,)))
                now[0] += 4 * 0.005 + 0.001  # past the command's due time
                reply()
                act.latest()
                counts = act.health().error_counts
                assert counts.get("excess_reply", 0) == 1, dict(counts)
        finally:
            peer.shutdown()

    asyncio.run(main())
