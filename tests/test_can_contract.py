"""Contract suites for ``JointActuators`` and ``ForceSensor``, run on every backend.

Written once against the protocols of ``companion.drivers.base``; each backend provides
a *factory*: a zero-argument callable returning an async context manager that yields an
**unopened** backend plus a way to let time pass (``advance``) and, for the force
sensor, a way to set the wrench the plant applies. Here the factories are the CAN
drivers against the wire-level emulators of ``companion.sim.can_devices`` on a python-can
``virtual`` bus, and the in-process sim backends of ``companion.sim.backends`` on a
``SimWorld`` (joints: ``advance`` steps the world; force sensor: a background task steps
it in real time, so ``tare`` sees new samples). More backends go into
``JOINT_FACTORIES`` / ``FORCE_FACTORIES`` (or call :func:`joint_actuator_contract` /
:func:`force_sensor_contract` with their own factory).
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import math
import time
import uuid
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from companion.drivers.base import (
    DeviceNotOpenError,
    ForceSensor,
    JointActuators,
    JointTorqueCommand,
)
from companion.drivers.can.bus import CanBusConfig
from companion.drivers.can.force_sensor import CanForceSensor
from companion.drivers.can.mit_codec import AK60_6, AK70_10, AK80_9, MitJointConfig
from companion.drivers.can.servos import CanJointActuators
from companion.sim.can_devices import ForceSensorEmulator, MitServoEmulator

REPO = Path(__file__).resolve().parents[1]
RFT_DBC = REPO / "config" / "can" / "robotous_rft.dbc"

# --------------------------------------------------------------------------------------
# Backend handles and factories
# --------------------------------------------------------------------------------------


@dataclass
class JointBackend:
    """An unopened JointActuators plus test hooks.

    ``advance`` lets one control period pass (real time for the CAN backend, a sim step
    for an in-process backend); ``test_torque_nm`` is a torque every joint can take.
    """

    actuators: JointActuators
    advance: Callable[[], Awaitable[None]]
    test_torque_nm: float = 1.0


@dataclass
class ForceBackend:
    """An unopened ForceSensor plus test hooks.

    ``set_wrench`` sets the wrench (Fx, Fy, Fz N, Tx, Ty, Tz N·m) the plant applies, in
    the sample's frame (x = contact normal); ``force_tol_n``/``torque_tol_nm`` are the
    backend's resolution.
    """

    sensor: ForceSensor
    advance: Callable[[], Awaitable[None]]
    set_wrench: Callable[[Sequence[float]], None]
    force_tol_n: float = 0.05
    torque_tol_nm: float = 0.002


JointBackendFactory = Callable[[], contextlib.AbstractAsyncContextManager[JointBackend]]
ForceBackendFactory = Callable[[], contextlib.AbstractAsyncContextManager[ForceBackend]]


class RigidJointsPort:
    """Tiny real-dynamics plant: each joint a rigid inertia with viscous damping.

    ``I qdd = tau - b qd``, integrated (semi-implicit Euler) over the wall-clock time since
    the previous torque command, holding the previous torques (zero-order hold).
    """

    def __init__(self, n: int, inertia: float = 0.01, damping: float = 0.02) -> None:
        self.q = [0.0] * n
        self.qd = [0.0] * n
        self.tau = [0.0] * n
        self.inertia = inertia
        self.damping = damping
        self._t = time.monotonic()

    def joint_state(self) -> tuple[Sequence[float], Sequence[float], Sequence[float]]:
        return tuple(self.q), tuple(self.qd), tuple(self.tau)

    def apply_joint_torques(self, torques: Sequence[float]) -> None:
        now = time.monotonic()
        dt = min(now - self._t, 0.01)
        self._t = now
        for i in range(len(self.q)):
            qdd = (self.tau[i] - self.damping * self.qd[i]) / self.inertia
            self.qd[i] += qdd * dt
            self.q[i] += self.qd[i] * dt
        self.tau = [float(t) for t in torques]


class SettableWrenchPort:
    """Wrench source for the force-sensor emulator, in the sensor frame."""

    def __init__(self) -> None:
        self.wrench: tuple[float, ...] = (0.0,) * 6

    def contact_wrench(self) -> Sequence[float]:
        return self.wrench


#: Mixed models, a mirrored joint and zero offsets, so the suite exercises the mapping.
CAN_JOINTS = (
    MitJointConfig(can_id=0x11, limits=AK80_9, direction=1, zero_offset_rad=0.0),
    MitJointConfig(can_id=0x12, limits=AK70_10, direction=-1, zero_offset_rad=0.3),
    MitJointConfig(can_id=0x13, limits=AK60_6, direction=1, zero_offset_rad=-0.2),
)


def _channel() -> str:
    return f"test-can-{uuid.uuid4().hex[:8]}"


@contextlib.asynccontextmanager
async def can_joint_backend() -> AsyncIterator[JointBackend]:
    """CanJointActuators against MitServoEmulator on a private virtual bus."""
    channel = _channel()
    port = RigidJointsPort(len(CAN_JOINTS))
    emulator = MitServoEmulator(channel, CAN_JOINTS, port, command_timeout_s=0.5)
    emulator.start()
    actuators = CanJointActuators(
        CanBusConfig("virtual", channel), CAN_JOINTS, "arm.can", reply_timeout_s=0.05
    )
    try:
        yield JointBackend(actuators, lambda: asyncio.sleep(0.003), test_torque_nm=1.0)
    finally:
        await actuators.close()
        emulator.stop()


class _ForceSensorFrameAdapter:
    """Maps sample-frame wrenches to the sensor frame for ``axes=("+z", "+x", "+y")``."""

    def __init__(self, port: SettableWrenchPort) -> None:
        self.port = port

    def __call__(self, w: Sequence[float]) -> None:
        # sample x = sensor z, sample y = sensor x, sample z = sensor y
        self.port.wrench = (w[1], w[2], w[0], w[4], w[5], w[3])


@contextlib.asynccontextmanager
async def can_force_backend() -> AsyncIterator[ForceBackend]:
    """CanForceSensor (RFT DBC, sensor z = contact normal) against ForceSensorEmulator."""
    channel = _channel()
    port = SettableWrenchPort()
    emulator = ForceSensorEmulator(channel, port, RFT_DBC, rate_hz=500.0)
    emulator.start()
    sensor = CanForceSensor(
        CanBusConfig("virtual", channel), RFT_DBC, "arm.force", axes=("+z", "+x", "+y")
    )
    try:
        yield ForceBackend(sensor, lambda: asyncio.sleep(0.004), _ForceSensorFrameAdapter(port))
    finally:
        await sensor.close()
        emulator.stop()


@contextlib.asynccontextmanager
async def sim_joint_backend() -> AsyncIterator[JointBackend]:
    """SimJointActuators on a SimWorld (coupled arm, platform landed); ``advance`` is one
    2 ms control period = two 1 ms world steps (the test owns the clock)."""
    from companion.sim.backends import SimJointActuators
    from companion.sim.world import SimWorld

    world = SimWorld()
    actuators = SimJointActuators(world)

    async def advance() -> None:
        world.step(0.001)
        world.step(0.001)
        await asyncio.sleep(0)

    try:
        yield JointBackend(actuators, advance, test_torque_nm=1.0)
    finally:
        await actuators.close()


@contextlib.asynccontextmanager
async def sim_force_backend() -> AsyncIterator[ForceBackend]:
    """SimForceSensor on a SimWorld (no wall contact: the wrench is the world's sensor
    load); a background task steps the world in real time (1 kHz), as a device streams."""
    from companion.sim.backends import SimForceSensor
    from companion.sim.world import SimWorld

    world = SimWorld()
    clock = asyncio.create_task(world.run_realtime(0.001))
    sensor = SimForceSensor(world)
    try:
        yield ForceBackend(sensor, lambda: asyncio.sleep(0.004), world.set_sensor_load)
    finally:
        await sensor.close()
        clock.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await clock


JOINT_FACTORIES: dict[str, JointBackendFactory] = {
    "can": can_joint_backend,
    "sim": sim_joint_backend,
}
FORCE_FACTORIES: dict[str, ForceBackendFactory] = {
    "can": can_force_backend,
    "sim": sim_force_backend,
}

# --------------------------------------------------------------------------------------
# JointActuators contract
# --------------------------------------------------------------------------------------


async def _cycles(b: JointBackend, torques: Sequence[float], n: int) -> None:
    for _ in range(n):
        b.actuators.send_torques(JointTorqueCommand(time.monotonic(), tuple(torques)))
        await b.advance()


async def joint_conforms(factory: JointBackendFactory) -> None:
    async with factory() as b:
        assert isinstance(b.actuators, JointActuators)
        assert isinstance(b.actuators.joint_count, int) and b.actuators.joint_count > 0


async def joint_lifecycle_idempotent(factory: JointBackendFactory) -> None:
    async with factory() as b:
        a = b.actuators
        zero = JointTorqueCommand(0.0, (0.0,) * a.joint_count)
        with pytest.raises(DeviceNotOpenError):
            a.send_torques(zero)
        await a.open()
        await a.open()
        await a.close()
        await a.close()
        with pytest.raises(DeviceNotOpenError):
            a.send_torques(zero)
        async with a as entered:
            assert entered is a
        with pytest.raises(DeviceNotOpenError):
            a.send_torques(zero)


async def joint_samples_after_enable(factory: JointBackendFactory) -> None:
    async with factory() as b, b.actuators as a:
        await a.enable()
        n = a.joint_count
        seqs, stamps = [], []
        for _ in range(20):
            a.send_torques(JointTorqueCommand(time.monotonic(), (0.0,) * n))
            await b.advance()
            s = a.latest()
            if s is not None:
                seqs.append(s.seq)
                stamps.append(s.stamp_s)
        s = a.latest()
        assert s is not None
        for field in (s.position_rad, s.velocity_rad_s, s.torque_nm, s.temperature_c):
            assert len(field) == n
            assert all(math.isfinite(x) for x in field)
        assert len(s.error_code) == n and all(isinstance(c, int) for c in s.error_code)
        assert s.error_code == (0,) * n
        assert seqs == sorted(seqs) and seqs[-1] > seqs[0], "seq must grow with new data"
        assert stamps == sorted(stamps)


async def joint_health_clean_run(factory: JointBackendFactory) -> None:
    async with factory() as b, b.actuators as a:
        await a.enable()
        await _cycles(b, (0.0,) * a.joint_count, 20)
        h = a.health()
        assert h.connected
        assert h.samples > 0
        assert h.errors == 0, dict(h.error_counts)
        assert 0.0 <= h.last_sample_age_s < 0.5


async def joint_send_never_blocks(factory: JointBackendFactory) -> None:
    async with factory() as b, b.actuators as a:
        await a.enable()
        # a plain call, never a coroutine: it cannot wait on the bus (its cost is measured in
        # bench/bench_can.py, not asserted against the wall clock here)
        assert not inspect.iscoroutinefunction(a.send_torques)
        for _ in range(50):
            assert a.send_torques(JointTorqueCommand(0.0, (0.0,) * a.joint_count)) is None
        with pytest.raises(ValueError):
            a.send_torques(JointTorqueCommand(0.0, (0.0,) * (a.joint_count + 1)))


async def joint_torque_sign(factory: JointBackendFactory) -> None:
    """A positive joint torque accelerates that joint positively (joint frame)."""
    async with factory() as b, b.actuators as a:
        await a.enable()
        n = a.joint_count
        await _cycles(b, (0.0,) * n, 3)
        for k in range(n):
            plus = [0.0] * n
            plus[k] = b.test_torque_nm
            s0 = a.latest()
            assert s0 is not None
            await _cycles(b, plus, 10)
            s1 = a.latest()
            assert s1 is not None
            await _cycles(b, [-x for x in plus], 10)
            s2 = a.latest()
            assert s2 is not None
            dv_plus = s1.velocity_rad_s[k] - s0.velocity_rad_s[k]
            dv_minus = s2.velocity_rad_s[k] - s1.velocity_rad_s[k]
            assert dv_plus > 0 > dv_minus, (k, dv_plus, dv_minus)
            assert s1.torque_nm[k] > 0, (k, s1.torque_nm)


async def joint_disable_enable(factory: JointBackendFactory) -> None:
    async with factory() as b, b.actuators as a:
        await a.enable()
        await _cycles(b, (0.0,) * a.joint_count, 5)
        await a.disable()
        await a.enable()
        await _cycles(b, (0.0,) * a.joint_count, 5)
        assert a.latest() is not None
        assert a.health().connected


JOINT_CHECKS: list[Callable[[JointBackendFactory], Awaitable[None]]] = [
    joint_conforms,
    joint_lifecycle_idempotent,
    joint_samples_after_enable,
    joint_health_clean_run,
    joint_send_never_blocks,
    joint_torque_sign,
    joint_disable_enable,
]


async def joint_actuator_contract(factory: JointBackendFactory) -> None:
    """Run every JointActuators contract check on one backend factory."""
    for check in JOINT_CHECKS:
        await check(factory)


# --------------------------------------------------------------------------------------
# ForceSensor contract
# --------------------------------------------------------------------------------------


async def _wait_sample(b: ForceBackend, after_seq: int = -1, cycles: int = 50) -> None:
    for _ in range(cycles):
        s = b.sensor.latest()
        if s is not None and s.seq > after_seq:
            return
        await b.advance()
    raise AssertionError("no new force sample")


async def force_conforms(factory: ForceBackendFactory) -> None:
    async with factory() as b:
        assert isinstance(b.sensor, ForceSensor)


async def force_lifecycle_idempotent(factory: ForceBackendFactory) -> None:
    async with factory() as b:
        s = b.sensor
        with pytest.raises(DeviceNotOpenError):
            await s.tare(1)
        await s.open()
        await s.open()
        await s.close()
        await s.close()
        async with s as entered:
            assert entered is s
            await _wait_sample(b)


async def force_samples_stream(factory: ForceBackendFactory) -> None:
    async with factory() as b, b.sensor as s:
        b.set_wrench((3.0, -1.0, 2.0, 0.1, -0.05, 0.02))
        await _wait_sample(b)
        seqs, stamps = [], []
        for _ in range(10):
            await b.advance()
            x = s.latest()
            assert x is not None
            seqs.append(x.seq)
            stamps.append(x.stamp_s)
        assert seqs == sorted(seqs) and seqs[-1] > seqs[0]
        assert stamps == sorted(stamps)
        x = s.latest()
        assert x is not None
        assert x.force_n == pytest.approx((3.0, -1.0, 2.0), abs=b.force_tol_n)
        assert x.torque_nm == pytest.approx((0.1, -0.05, 0.02), abs=b.torque_tol_nm)
        h = s.health()
        assert h.connected and h.samples > 0 and h.errors == 0, dict(h.error_counts)
        assert 0.0 <= h.last_sample_age_s < 0.5


async def force_tare(factory: ForceBackendFactory) -> None:
    """Tare removes the resting wrench; a push along +x then reads as +x."""
    async with factory() as b, b.sensor as s:
        rest = (1.5, -0.7, 9.81 * 0.2, 0.03, -0.02, 0.01)
        b.set_wrench(rest)
        await _wait_sample(b)
        await s.tare(10)
        await b.advance()
        x = s.latest()
        assert x is not None
        assert x.force_n == pytest.approx((0.0, 0.0, 0.0), abs=b.force_tol_n)
        assert x.torque_nm == pytest.approx((0.0, 0.0, 0.0), abs=b.torque_tol_nm)
        b.set_wrench((rest[0] + 5.0, *rest[1:]))
        seq = x.seq
        await _wait_sample(b, seq)
        await _wait_sample(b, seq + 1)
        x = s.latest()
        assert x is not None
        assert x.force_n[0] == pytest.approx(5.0, abs=b.force_tol_n)
        assert x.force_n[1:] == pytest.approx((0.0, 0.0), abs=b.force_tol_n)


FORCE_CHECKS: list[Callable[[ForceBackendFactory], Awaitable[None]]] = [
    force_conforms,
    force_lifecycle_idempotent,
    force_samples_stream,
    force_tare,
]


async def force_sensor_contract(factory: ForceBackendFactory) -> None:
    """Run every ForceSensor contract check on one backend factory."""
    for check in FORCE_CHECKS:
        await check(factory)


# --------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("check", JOINT_CHECKS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("backend", sorted(JOINT_FACTORIES))
def test_joint_actuator_contract(backend: str, check: Callable[..., Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(check(JOINT_FACTORIES[backend]), timeout=20))


@pytest.mark.parametrize("check", FORCE_CHECKS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("backend", sorted(FORCE_FACTORIES))
def test_force_sensor_contract(backend: str, check: Callable[..., Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(check(FORCE_FACTORIES[backend]), timeout=20))
